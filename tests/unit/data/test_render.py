import multiprocessing as mp
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from model.data.render import (
    Lighting,
    Renderer,
    default_renderer,
    overlay,
    projection_matrix,
    vertex_normals,
)

SIZE = (64, 48)  # (W, H): not square, so x/y mix-ups show
K = np.array([[60.0, 0.0, 30.5], [0.0, 60.0, 22.0], [0.0, 0.0, 1.0]])


def _sphere(radius: float = 0.3, subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int64)


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(samples=0)


def _centroid(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean(), ys.mean()])


def test_sphere_lands_where_the_pinhole_projects_its_centre(renderer: Renderer) -> None:
    v, f = _sphere()
    for centre in ([0.0, 0.0, 3.0], [0.4, -0.2, 2.5], [-0.5, 0.3, 4.0]):
        out = renderer.render(v + np.float32(centre), f, (0.8, 0.2, 0.2), K, SIZE)
        assert out.image.shape == (SIZE[1], SIZE[0], 3) and out.mask.shape == (SIZE[1], SIZE[0])
        expected = (K @ np.array(centre))[:2] / centre[2]
        np.testing.assert_allclose(_centroid(out.mask), expected, atol=0.35)
        # apparent radius of a sphere of radius r at distance d: f r / sqrt(d^2 - r^2)
        d = np.linalg.norm(centre)
        radius_px = 60.0 * 0.3 / np.sqrt(d**2 - 0.3**2)
        area = np.pi * radius_px**2
        assert abs(out.mask.sum() - area) < 0.12 * area


def test_rotation_and_translation_equal_pre_transformed_vertices(renderer: Renderer) -> None:
    v, f = _sphere()
    v = v * np.array([1.0, 2.0, 0.5], np.float32)  # an ellipsoid, so rotation shows
    colors = np.clip(v / 0.6 + 0.5, 0, 1)
    c, s = np.cos(0.7), np.sin(0.7)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    trans = np.array([0.1, 0.05, 3.0])
    a = renderer.render(v, f, colors, K, SIZE, rotation=rot, translation=trans).image
    b = renderer.render(v @ rot.T + trans, f, colors, K, SIZE).image
    assert np.abs(a.astype(int) - b).max() <= 2


def test_background_is_kept_outside_the_mesh(renderer: Renderer) -> None:
    rng = np.random.default_rng(0)
    bg = rng.integers(0, 256, size=(SIZE[1], SIZE[0], 3), dtype=np.uint8)
    v, f = _sphere()
    out = renderer.render(v + np.float32([0, 0, 3]), f, (0.1, 0.9, 0.1), K, SIZE, background=bg)
    np.testing.assert_array_equal(out.image[~out.mask], bg[~out.mask])
    assert np.abs(out.image[out.mask].astype(int) - bg[out.mask]).mean() > 20
    empty = renderer.render(v + np.float32([0, 0, -3]), f, (1, 1, 1), K, SIZE, background=bg)
    assert not empty.mask.any()  # behind the camera: nothing drawn
    np.testing.assert_array_equal(empty.image, bg)


def test_back_face_culling_changes_nothing_on_a_closed_mesh(renderer: Renderer) -> None:
    v, f = _sphere()
    v = v + np.float32([0.1, 0.0, 2.0])
    plain = renderer.render(v, f, (0.5, 0.5, 0.9), K, SIZE)
    culled = renderer.render(v, f, (0.5, 0.5, 0.9), K, SIZE, cull_back_faces=True)
    np.testing.assert_array_equal(plain.mask, culled.mask)
    assert np.abs(plain.image.astype(int) - culled.image).max() <= 1


def test_culling_keeps_triangles_wound_counter_clockwise_seen_from_outside(
    renderer: Renderer,
) -> None:
    # seen from the camera (looking along +z, y down), this triangle winds counter-clockwise
    # in the usual right-handed sense: its normal (right-hand rule) points at the camera
    tri = np.array([[-0.5, -0.5, 2.0], [0.0, 0.5, 2.0], [0.5, -0.5, 2.0]], np.float32)
    normal = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    assert normal[2] < 0  # towards the camera at the origin
    faces = np.array([[0, 1, 2]])
    kept = renderer.render(tri, faces, (1, 1, 1), K, SIZE, cull_back_faces=True)
    dropped = renderer.render(tri, faces[:, ::-1], (1, 1, 1), K, SIZE, cull_back_faces=True)
    both = renderer.render(tri, faces[:, ::-1], (1, 1, 1), K, SIZE)
    assert kept.mask.sum() > 100 and not dropped.mask.any() and both.mask.sum() > 100


def test_light_from_the_camera_is_brighter_than_from_behind(renderer: Renderer) -> None:
    v, f = _sphere()
    v = v + np.float32([0, 0, 2.5])
    front = Lighting(direction=(0.0, 0.0, -1.0), ambient=0.1, diffuse=0.9, specular=0.0)
    back = Lighting(direction=(0.0, 0.0, 1.0), ambient=0.1, diffuse=0.9, specular=0.0)
    lit = renderer.render(v, f, (0.8, 0.8, 0.8), K, SIZE, lighting=front)
    dark = renderer.render(v, f, (0.8, 0.8, 0.8), K, SIZE, lighting=back)
    assert lit.image[lit.mask].mean() > 3 * dark.image[dark.mask].mean()
    # shading falls off towards the silhouette under a headlight
    cx, cy = np.round(_centroid(lit.mask)).astype(int)
    ys, xs = np.nonzero(lit.mask)
    rim = np.argmax((xs - cx) ** 2 + (ys - cy) ** 2)
    assert lit.image[cy, cx].mean() > lit.image[ys[rim], xs[rim]].mean()


def test_projection_matrix_maps_pixel_centres() -> None:
    p = projection_matrix(K, *SIZE)
    point = np.array([0.2, -0.1, 2.0, 1.0])
    clip = p @ point
    ndc = clip[:2] / clip[3]
    uv = (K @ point[:3])[:2] / point[2]
    window = (ndc + 1.0) / 2.0 * np.array(SIZE)  # GL window coordinates, pixel centres at +0.5
    np.testing.assert_allclose(window, uv + 0.5)


def test_vertex_normals_point_outwards() -> None:
    v, f = _sphere(radius=1.0)
    n = vertex_normals(v, f)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert (np.sum(n * v, axis=1) > 0.99).all()


def test_overlay_blends_only_under_the_mesh() -> None:
    photo = np.full((SIZE[1], SIZE[0], 3), 40, np.uint8)
    v, f = _sphere()
    out = overlay(photo, v + np.float32([0, 0, 1.2]), f, K, color=(1.0, 1.0, 1.0), alpha=0.5)
    assert out.shape == photo.shape and out.dtype == np.uint8
    changed = (out != photo).any(axis=2)
    assert 0.1 < changed.mean() < 0.6
    np.testing.assert_array_equal(out[0, 0], photo[0, 0])
    with pytest.raises(ValueError, match="uint8"):
        overlay(photo.astype(np.float32), v, f, K)


def test_draw_without_a_mesh_is_an_error() -> None:
    with pytest.raises(RuntimeError, match="set_mesh"):
        Renderer().draw(K, SIZE)


def test_default_renderer_is_shared_within_a_process() -> None:
    assert default_renderer() is default_renderer()
    assert default_renderer(samples=4) is not default_renderer()


def test_several_renderers_in_one_process_do_not_mix_up_their_contexts() -> None:
    v, f = _sphere()
    a, b = Renderer(), Renderer(samples=4)
    first = a.render(v + np.float32([0, 0, 3]), f, (1, 1, 1), K, SIZE)
    b.render(v + np.float32([0.3, 0, 2]), f, (1, 0, 0), K, (32, 32))
    again = a.render(v + np.float32([0, 0, 3]), f, (1, 1, 1), K, SIZE)
    np.testing.assert_array_equal(first.image, again.image)
    a.release()
    b.release()


def _render_in_child(_: int) -> int:
    v, f = _sphere()
    return int(default_renderer().render(v + np.float32([0, 0, 3]), f, (1, 1, 1), K, SIZE)
               .mask.sum())


def test_renders_in_a_forked_worker_after_the_parent_rendered(renderer: Renderer) -> None:
    # a DataLoader worker is forked; Mesa deadlocks there if the parent ran rasteriser threads
    v, f = _sphere()
    expected = int(renderer.render(v + np.float32([0, 0, 3]), f, (1, 1, 1), K, SIZE).mask.sum())
    default_renderer().render(v, f, (1, 1, 1), K, SIZE)  # the parent holds a context
    with mp.get_context("fork").Pool(1) as pool:
        result = pool.map_async(_render_in_child, [0])
        result.wait(60)
        assert result.ready(), "the forked worker hung creating its GL context"
        assert result.get() == [expected]


def test_importing_the_data_modules_imports_no_gl_or_opencv() -> None:
    code = ("import sys, model.data.render, model.data.synthetic, model.data.shards; "
            "sys.exit(any(m in sys.modules for m in ('moderngl', 'cv2', 'trimesh')))")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
