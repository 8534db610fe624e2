import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from model.body.smpl import load_default_body
from model.cli import main as cli_main
from model.config import AppearanceConfig, PoseConfig, RigConfig, SynthConfig
from model.data import synthetic
from model.data.collate import collate_multiview
from model.data.crop import PAD_VALUE, CropTransform, points_to_crop
from model.data.render import Renderer
from model.data.shards import ShardError, ShardReader, SyntheticMultiView, decode_jpeg
from model.data.synthetic import SynthAssets, SynthError, generate_sample, write_dataset

TINY = SynthConfig(num_samples=3, samples_per_shard=2, crop_size=48,
                   rig=RigConfig(num_views=(1, 3), image_size=(320, 240),
                                 focal_px=(250.0, 400.0), distance_m=(3.0, 5.0)))
PLAIN = AppearanceConfig(clutter=(0, 0), occluder_prob=0.0, color_jitter=0.0,
                         noise_std=(0.0, 0.0), blur_prob=0.0)


@pytest.fixture(scope="module")
def body():  # type: ignore[no-untyped-def]
    return load_default_body()


@pytest.fixture(scope="module")
def assets(body) -> SynthAssets:  # type: ignore[no-untyped-def]
    return SynthAssets.from_body(body)


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer()


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "tiny"
    write_dataset(out, TINY, progress=False)
    return out


def _dilate(mask: np.ndarray) -> np.ndarray:
    """`mask` grown by one pixel (8-neighbourhood)."""
    out = mask.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            out |= np.roll(mask, (dy, dx), axis=(0, 1))
    return out


def _files(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


def test_writes_shards_and_a_manifest(dataset_dir: Path) -> None:
    files = _files(dataset_dir)
    assert set(files) == {"manifest.json", "shard-00000.tar", "shard-00000.index.json",
                          "shard-00001.tar", "shard-00001.index.json"}
    manifest = json.loads(files["manifest.json"])
    assert manifest["num_samples"] == 3 and manifest["config"]["crop_size"] == 48
    assert [len(s["num_views"]) for s in manifest["shards"]] == [2, 1]
    assert manifest["bytes"] == len(files["shard-00000.tar"]) + len(files["shard-00001.tar"])


def test_same_seed_same_bytes_other_seed_other_bytes(dataset_dir: Path, tmp_path: Path) -> None:
    write_dataset(tmp_path / "again", TINY, progress=False)
    assert _files(tmp_path / "again") == _files(dataset_dir)
    write_dataset(tmp_path / "other", dataclasses.replace(TINY, seed=1), progress=False)
    assert _files(tmp_path / "other")["shard-00000.tar"] != _files(dataset_dir)["shard-00000.tar"]


def test_refuses_to_overwrite(dataset_dir: Path) -> None:
    with pytest.raises(SynthError, match="not empty"):
        write_dataset(dataset_dir, TINY, progress=False)


def test_dataset_yields_multiview_samples(dataset_dir: Path) -> None:
    ds = SyntheticMultiView(dataset_dir)
    assert len(ds) == 3
    for i in range(3):
        s = ds[i]
        v = ds.num_views(i)
        assert s.num_views == v and 1 <= v <= 3
        assert s.images.shape == (v, 3, 48, 48) and s.images.dtype == torch.float32
        assert s.boxes.shape == (v, 4) and s.crop_matrix.shape == (v, 2, 3)
        assert s.gt_betas.shape == (10,) and s.gt_body_pose.shape == (23, 3, 3)
        assert s.gt_global_orient.shape == (v, 3, 3) and s.gt_joints3d.shape == (v, 17, 3)
        assert s.gt_joints2d.shape == (v, 17, 2) and s.joints_vis.shape == (v, 17)
        assert bool(s.has_smpl) and bool(s.has_joints3d)
        assert (s.gt_joints3d[..., 2] > 1.0).all()  # metres in front of each camera
        # the crop box is square and the matrix maps its corners onto the crop
        side = s.boxes[:, 2] - s.boxes[:, 0]
        torch.testing.assert_close(side, s.boxes[:, 3] - s.boxes[:, 1])
        corner = s.crop_matrix[:, :, :2] @ s.boxes[:, :2, None] + s.crop_matrix[:, :, 2:]
        torch.testing.assert_close(corner[..., 0], torch.zeros(v, 2), atol=1e-3, rtol=0)
    batch = collate_multiview([ds[0], ds[1], ds[2]])
    assert batch.view_mask.sum().item() == sum(ds.num_views(i) for i in range(3))


def test_loading_some_views_equals_selecting_them(dataset_dir: Path) -> None:
    ds = SyntheticMultiView(dataset_dir)
    index = max(range(3), key=ds.num_views)
    full = ds[index]
    views = [full.num_views - 1, 0]
    part = ds.load_views(index, views)
    torch.testing.assert_close(part.images, full.images[views])
    torch.testing.assert_close(part.gt_joints2d, full.gt_joints2d[views])
    torch.testing.assert_close(part.gt_betas, full.gt_betas)
    small = SyntheticMultiView(dataset_dir, image_size=32).load_views(index, views)
    assert small.images.shape[-2:] == (32, 32)
    torch.testing.assert_close(small.boxes, part.boxes)  # same box, coarser crop
    with pytest.raises(IndexError):
        ds.load_views(index, [full.num_views])
    with pytest.raises(ShardError, match="full images"):
        ShardReader(dataset_dir).load(index, full_images=True)


def test_ground_truth_is_one_body_seen_by_each_camera(dataset_dir: Path, body) -> None:  # type: ignore[no-untyped-def]
    reader = ShardReader(dataset_dir)
    for i in range(len(reader)):
        a = reader.load(i).arrays
        v = a["joints3d"].shape[0]
        with torch.no_grad():
            out = body(torch.from_numpy(a["betas"])[None].expand(v, 10),
                       torch.from_numpy(a["body_pose"])[None].expand(v, 23, 3, 3),
                       torch.from_numpy(a["global_orient"]),
                       torch.from_numpy(a["cam_t"]))
        # the SMPL convention of the datasets: camera-frame root orientation + cam_t
        torch.testing.assert_close(out.h36m_joints, torch.from_numpy(a["joints3d"]),
                                   atol=2e-4, rtol=0)
        np.testing.assert_allclose(a["global_orient"],
                                   a["cam_rotation"] @ a["world_global_orient"], atol=1e-5)
        for j in range(v):
            uvw = a["joints3d"][j] @ a["k"][j].T
            np.testing.assert_allclose(uvw[:, :2] / uvw[:, 2:], a["joints2d_full"][j], atol=1e-2)
            t = CropTransform(tuple(a["crop_center"][j]), float(a["crop_side"][j]), 48)
            crop_px = points_to_crop(a["joints2d_full"][j].astype(np.float64), t)
            np.testing.assert_allclose(crop_px / 48 - 0.5, a["joints2d"][j], atol=1e-4)
            inside = (np.abs(a["joints2d"][j]) <= 0.5).all(axis=1)
            np.testing.assert_array_equal(a["joints_vis"][j], inside.astype(np.float32))


def test_joints_reproject_onto_the_rendered_body(assets: SynthAssets, renderer: Renderer,
                                                 monkeypatch: pytest.MonkeyPatch, body) -> None:  # type: ignore[no-untyped-def]
    # a black background and no clutter or noise: the stored crop's lit pixels are the body
    monkeypatch.setattr(synthetic, "random_background",
                        lambda rng, w, h: np.zeros((h, w, 3), np.uint8))
    config = dataclasses.replace(TINY, crop_size=96, appearance=PLAIN, jpeg_quality=95,
                                 rig=dataclasses.replace(TINY.rig, num_views=(4, 4)))
    rec = generate_sample(7, config, assets, renderer)
    a = rec.arrays
    for j, jpeg in enumerate(rec.crops):
        silhouette = decode_jpeg(jpeg).max(axis=2) > 12  # the back of the torso is dark
        uv = np.round((a["joints2d"][j] + 0.5) * 96).astype(int)  # crop pixels, centres at ints
        uv = np.clip(uv[a["joints_vis"][j] > 0], 0, 95)
        # joints lie inside the body, so they project onto its silhouette (within a pixel)
        assert _dilate(silhouette)[uv[:, 1], uv[:, 0]].all()
        # redraw the body from the ground truth alone through the crop camera
        with torch.no_grad():
            out = body(torch.from_numpy(a["betas"])[None],
                       torch.from_numpy(a["body_pose"])[None],
                       torch.from_numpy(a["global_orient"][j])[None],
                       torch.from_numpy(a["cam_t"][j])[None])
        t = CropTransform(tuple(a["crop_center"][j]), float(a["crop_side"][j]), 96)
        k_crop = np.vstack([t.matrix, [0, 0, 1]]) @ a["k"][j]
        mask = Renderer().render(out.vertices[0].numpy(), assets.faces, (1, 1, 1), k_crop,
                                 (96, 96)).mask
        # equal up to the one-pixel JPEG and sampling fringe
        assert (mask & ~_dilate(silhouette)).sum() <= 0.01 * mask.sum()
        assert (silhouette & ~_dilate(mask)).sum() <= 0.01 * silhouette.sum()
        assert (mask & silhouette).sum() / (mask | silhouette).sum() > 0.8


def test_an_upright_body_facing_the_camera_has_root_rx_pi(assets: SynthAssets,
                                                          renderer: Renderer) -> None:
    still = RigConfig(num_views=(1, 1), azimuth_deg=(0.0, 0.0), elevation_deg=(0.0, 0.0),
                      roll_deg=(0.0, 0.0), aim_jitter_m=0.0, image_size=(200, 200),
                      focal_px=(200.0, 200.0))
    pose = PoseConfig(families=("standing",), jitter_deg=0.0, tilt_deg=0.0)
    config = dataclasses.replace(TINY, rig=still, pose=pose)
    rec = generate_sample(0, config, assets, renderer)
    np.testing.assert_allclose(rec.arrays["global_orient"][0], np.diag([1.0, -1.0, -1.0]),
                               atol=1e-5)
    # the body's left (+x in SMPL) is on the image's right, its head at the top
    j2d = rec.arrays["joints2d"][0]
    l_shoulder, r_shoulder, pelvis, head = j2d[11], j2d[14], j2d[0], j2d[10]
    assert l_shoulder[0] > r_shoulder[0] and head[1] < pelvis[1]


def test_cli_writes_a_dataset_and_reports_bad_requests(tmp_path: Path) -> None:
    out = tmp_path / "cli"
    args = ["synth", "--out", str(out), "--num-samples", "2", "--crop-size", "32",
            "--views", "1", "2", "--rig", "ring4", "--seed", "3", "--no-progress"]
    assert cli_main(args) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["rig"]["name"] == "ring4"
    assert manifest["config"]["rig"]["num_views"] == [1, 2]
    assert manifest["config"]["seed"] == 3 and manifest["num_samples"] == 2
    assert cli_main(args) == 2  # not empty
    assert cli_main(["synth", "--out", str(tmp_path / "x"), "--rig", "nope"]) == 2
    assert cli_main(["synth", "--out", str(tmp_path / "y"), "--crop-size", "4"]) == 2


def test_full_images_are_stored_and_crops_cut_from_them(tmp_path: Path) -> None:
    config = dataclasses.replace(TINY, num_samples=1, full_images=True)
    write_dataset(tmp_path / "full", config, progress=False)
    stored = ShardReader(tmp_path / "full").load(0, full_images=True)
    assert stored.full_images[0].shape == (240, 320, 3)
    assert stored.crops[0].shape == (48, 48, 3)


@pytest.mark.slow
def test_worker_count_does_not_change_the_bytes(dataset_dir: Path, tmp_path: Path) -> None:
    write_dataset(tmp_path / "two", TINY, workers=2, progress=False)
    assert _files(tmp_path / "two") == _files(dataset_dir)


def test_close_up_views_are_cut_by_the_frame(assets: SynthAssets, renderer: Renderer) -> None:
    """A close-up's crop is drawn around the whole body, grey beyond the image's bottom edge,
    and its joints below that edge are not visible."""
    from model.data.crop import inside_image

    rig = dataclasses.replace(TINY.rig, num_views=(3, 3), visible_height=(0.45, 0.6))
    pose = PoseConfig(families=("standing",), jitter_deg=0.0, tilt_deg=0.0)
    config = dataclasses.replace(TINY, rig=rig, pose=pose, appearance=PLAIN)
    rec = generate_sample(0, config, assets, renderer)
    a = rec.arrays
    for j in range(3):
        w, h = (int(v) for v in a["image_size"][j])
        uv = a["joints2d_full"][j]
        below = uv[:, 1] > h - 0.5
        assert below.any() and not below.all()  # the ankles are cut off, the head is not
        np.testing.assert_array_equal(a["joints_vis"][j] > 0, ~below)
        side = float(a["crop_side"][j])
        assert a["crop_center"][j][1] + side / 2 > uv[:, 1].max()  # the crop holds the feet
        crop = decode_jpeg(rec.crops[j])
        t = CropTransform(tuple(a["crop_center"][j]), side, crop.shape[0])
        outside = ~inside_image(t, (w, h))
        assert outside.any()
        # grey, as the service pads a photo's crop (up to JPEG's ringing at the edge)
        assert abs(float(np.median(crop[outside])) - PAD_VALUE) <= 3
