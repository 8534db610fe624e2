"""The rigged GLB: a glTF skin over SMPL's joints whose skinning equation, applied to the
file as a viewer would, gives back the served body."""

import numpy as np
import pytest
import torch

from model.body.joints import SMPL_JOINT_NAMES, SMPL_PARENTS
from model.body.smpl import SMPL, load_default_body
from model.export.gltf import glb_chunks, read_accessor
from model.export.influences import fitted_influences, top_influences
from model.export.rigged import body_rig, rigged_glb, skin_rig
from tests.support.body import random_body_arrays
from tests.support.export import make_reconstruction

pytest.importorskip("trimesh")


@pytest.fixture(scope="module")
def body() -> SMPL:
    return load_default_body()


def _matrix(node: dict) -> np.ndarray:  # type: ignore[type-arg]
    """A node's local matrix T R S from its TRS (glTF 2.0, section 3.5.3)."""
    x, y, z, w = node.get("rotation", [0.0, 0.0, 0.0, 1.0])
    rot = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    out = np.eye(4)
    out[:3, :3] = rot * np.asarray(node.get("scale", [1.0, 1.0, 1.0]))
    out[:3, 3] = node.get("translation", [0.0, 0.0, 0.0])
    return out


def gltf_skinned_vertices(data: bytes) -> np.ndarray:
    """What a glTF viewer draws of the file's skinned mesh, in the scene's frame:
    ``v' = sum_k w_k inverse(G_mesh) G_{joint k} IBM_{joint k} v``."""
    tree, binary = glb_chunks(data)
    world: dict[int, np.ndarray] = {}

    def visit(index: int, parent: np.ndarray) -> None:
        world[index] = parent @ _matrix(tree["nodes"][index])
        for child in tree["nodes"][index].get("children", []):
            visit(child, world[index])

    for root in tree["scenes"][tree["scene"]]["nodes"]:
        visit(root, np.eye(4))
    (mesh_node,) = [i for i, n in enumerate(tree["nodes"]) if "skin" in n]
    skin = tree["skins"][tree["nodes"][mesh_node]["skin"]]
    ibm = read_accessor(tree, binary, skin["inverseBindMatrices"]).astype(np.float64)
    joint_matrices = np.stack([np.linalg.inv(world[mesh_node]) @ world[j] @ ibm[k]
                               for k, j in enumerate(skin["joints"])])  # (24, 4, 4)
    prim = tree["meshes"][tree["nodes"][mesh_node]["mesh"]]["primitives"][0]
    position = read_accessor(tree, binary, prim["attributes"]["POSITION"]).astype(np.float64)
    joints = read_accessor(tree, binary, prim["attributes"]["JOINTS_0"]).astype(np.int64)
    weights = read_accessor(tree, binary, prim["attributes"]["WEIGHTS_0"]).astype(np.float64)
    blended = np.einsum("mk,mkrc->mrc", weights, joint_matrices[joints])  # (M, 4, 4)
    homog = np.concatenate([position, np.ones((len(position), 1))], axis=1)
    out: np.ndarray = np.einsum("mrc,mc->mr", blended, homog)[:, :3]
    return out


def test_the_joints_are_smpls_tree_bound_at_the_shaped_rest_joints(body: SMPL) -> None:
    rec = make_reconstruction(body, np.random.default_rng(1), num_views=2)
    tree, binary = glb_chunks(rigged_glb(rec, body))
    skin = tree["skins"][0]
    names = [tree["nodes"][j]["name"] for j in skin["joints"]]
    assert names == list(SMPL_JOINT_NAMES)
    for k, j in enumerate(skin["joints"]):
        children = tree["nodes"][j].get("children", [])
        assert [skin["joints"].index(c) for c in children] == [
            c for c, p in enumerate(SMPL_PARENTS) if p == k]
    rig = body_rig(body, rec.betas)
    ibm = read_accessor(tree, binary, skin["inverseBindMatrices"])
    expected = np.tile(np.eye(4), (24, 1, 1))
    expected[:, :3, 3] = -rig.rest_joints
    np.testing.assert_allclose(ibm, expected, atol=1e-6)
    cameras = [n for n in tree["nodes"] if "camera" in n]
    assert [c["name"] for c in cameras] == ["view_0", "view_1"]
    assert tree["scenes"][0]["extras"]["betas"] == rec.betas.tolist()


def test_the_rest_mesh_is_the_shaped_t_pose_without_pose_correctives() -> None:
    body = SMPL.from_arrays(random_body_arrays(seed=3), "random")  # has posedirs
    assert body.posedirs is not None
    betas = np.linspace(-1.0, 1.0, 10)
    pose = np.tile(np.eye(3), (23, 1, 1))
    pose[15] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # left shoulder, 90 deg
    rec = make_reconstruction(body, np.random.default_rng(0), num_views=1)
    rec.betas, rec.body_pose = betas, pose
    with torch.no_grad():
        out = body(betas=torch.tensor(betas, dtype=torch.float32)[None],
                   body_pose=torch.from_numpy(pose).float()[None],
                   global_orient=torch.eye(3)[None])
    rec.vertices = out.vertices[0].numpy()
    data = rigged_glb(rec, body)
    tree, binary = glb_chunks(data)
    position = read_accessor(tree, binary, tree["meshes"][0]["primitives"][0]["attributes"]
                             ["POSITION"])
    v_shaped = (body.v_template + torch.einsum("s,mks->mk", torch.tensor(
        betas, dtype=torch.float32), body.shapedirs)).numpy()
    np.testing.assert_allclose(position, v_shaped, atol=1e-6)
    rig = tree["scenes"][0]["extras"]["rig"]
    assert rig["pose_correctives"] == "dropped"
    gap = np.linalg.norm(gltf_skinned_vertices(data) - rec.vertices, axis=1)
    assert rig["skinning_error_max_m"] == pytest.approx(gap.max(), abs=1e-5)
    assert gap.max() > 1e-3  # the correctives this body's posedirs would have added


def test_gltf_skinning_of_the_file_reproduces_the_served_vertices(body: SMPL) -> None:
    # Measured here (default body: no posedirs, so only the 4 influences cost anything; 12
    # poses of the synthetic prior with random betas, seed 2024, none of them fitted on): the
    # skinned file lies within 6.4 mm of the served vertices at its worst vertex in its worst
    # pose, 3.6 mm at the worst vertex of the median pose, 0.017 mm on average over all
    # vertices; the 4 largest weights renormalised give 15.6 mm and 12.1 mm (the fit of the
    # 7 largest weights alone, before the tree's neighbours were candidates: 7.8 mm). The
    # worst vertices are at the collar, weighted to 5-7 joints, with an arm raised. Over 100
    # poses, and the bound no 4 influences beat: bench/results/export.md.
    rng = np.random.default_rng(2024)  # poses the influences were not fitted on
    worst, fitted_worst, plain_worst = 0.0, [], []
    for _ in range(12):
        rec = make_reconstruction(body, rng, num_views=1)
        data = rigged_glb(rec, body)
        drawn = gltf_skinned_vertices(data)
        # the file holds the rig exactly (float32 storage)...
        np.testing.assert_allclose(drawn, skin_rig(body_rig(body, rec.betas), rec.body_pose),
                                   atol=2e-5)
        gap = np.linalg.norm(drawn - rec.vertices, axis=1)
        rig = glb_chunks(data)[0]["scenes"][0]["extras"]["rig"]
        assert rig["skinning_error_max_m"] == pytest.approx(gap.max(), abs=2e-5)
        assert rig["skinning_error_mean_m"] == pytest.approx(gap.mean(), abs=2e-6)
        assert gap.mean() < 1e-4
        worst = max(worst, float(gap.max()))
        fitted_worst.append(gap.max())
        plain = skin_rig(body_rig(body, rec.betas, fitted=False), rec.body_pose)
        plain_worst.append(np.linalg.norm(plain - rec.vertices, axis=1).max())
    # ...and the rig the served body to within the figures above
    assert worst < 7e-3
    assert np.median(fitted_worst) < 4.5e-3
    assert np.median(fitted_worst) < 0.5 * np.median(plain_worst)


def test_fitted_influences_are_4_normalised_weights_of_the_vertex_own_joints(
        body: SMPL) -> None:
    joints, weights = fitted_influences(body)
    full = body.lbs_weights.double().numpy()
    assert joints.shape == weights.shape == (body.num_vertices, 4)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-12)
    assert (weights >= 0).all()
    parents = np.array(SMPL_PARENTS)
    for vertex, slot in zip(*np.nonzero(weights > 0), strict=True):  # the vertex's own joints
        own = np.nonzero(full[vertex] > 0)[0]  # or a parent or child of one of them
        joint = joints[vertex, slot]
        assert joint in own or parents[joint] in own or (parents[own] == joint).any()
    assert (full[np.arange(len(joints))[:, None], joints][weights > 0] == 0).any()  # some do
    few = (full > 0).sum(axis=1) <= 4  # nothing to drop: the weights are kept exactly
    plain_joints, plain_weights = top_influences(full)
    np.testing.assert_array_equal(joints[few], plain_joints[few])
    np.testing.assert_allclose(weights[few], plain_weights[few], atol=1e-12)
    assert fitted_influences(body)[0] is joints  # fitted once per body


def test_a_body_that_did_not_make_the_reconstruction_is_refused(body: SMPL) -> None:
    other = SMPL.from_arrays(random_body_arrays(), "random")
    rec = make_reconstruction(other, np.random.default_rng(0), num_views=1)
    with pytest.raises(ValueError, match="vertices"):
        rigged_glb(rec, body)


@pytest.mark.gpu
def test_a_body_on_the_gpu_gives_the_same_rig(body: SMPL) -> None:
    # The Predictor keeps its body on UHMR_DEVICE; the rig is built on the CPU either way.
    import copy

    from model.export.influences import fitted_influences as fit

    rec = make_reconstruction(body, np.random.default_rng(5), num_views=2)
    on_gpu = copy.deepcopy(body).to("cuda")
    fit(on_gpu)  # its own cache entry, fitted from the GPU copy (CUDA's rounding may pick
    # other prior poses: the same figures, not the same bytes)
    tree, binary = glb_chunks(rigged_glb(rec, on_gpu))
    position = read_accessor(tree, binary, tree["meshes"][0]["primitives"][0]["attributes"]
                             ["POSITION"])
    np.testing.assert_allclose(position, body_rig(body, rec.betas).rest_vertices, atol=1e-6)
    assert tree["scenes"][0]["extras"]["rig"]["skinning_error_max_m"] < 9e-3
