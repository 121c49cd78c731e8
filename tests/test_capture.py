"""Capture I: session MCAP files (format, validation, bad files), synthetic sessions,
silhouettes, voxel carving and the capture workflow, on real components (open3d, OpenCV,
mcap, dask, SQLite)."""

from __future__ import annotations

import dataclasses
import io
import json

import numpy as np
import pytest

from pdbv.capture import (
    BackgroundModel,
    SilhouetteParams,
    SyntheticRig,
    VolumeSequence,
    VoxelGrid,
    build_lookup_table,
    carve,
    occupancy,
    occupancy_iou,
    render_session,
)
from pdbv.ingest import (
    Camera,
    MissingCalibrationError,
    SessionCorruptError,
    SessionMismatchError,
    SessionTruncatedError,
    UnknownEncodingError,
    calibration_from_opencv,
    load_bvh,
    read_session,
    write_session,
)
from pdbv.ingest.samples import sample_paths

SMALL_RIG = SyntheticRig(n_cameras=6, width=200, height=150, background_frames=4)


def _walk(frames: int = 6, step: int = 8):
    from pdbv.ingest import resample

    motion = load_bvh(next(p for p in sample_paths() if p.stem == "131_01"))
    return resample(motion.with_frames(slice(0, frames * step)), motion.frame_rate / step).with_frames(slice(0, frames))


@pytest.fixture(scope="module")
def synthetic():
    return render_session(_walk(), SMALL_RIG)


@pytest.fixture(scope="module")
def session(synthetic):
    return read_session(synthetic.mcap, "walk.mcap")


def _grid(synthetic, resolution=64):
    return VoxelGrid.from_bounds(synthetic.capture_volume, resolution)


# -- the format ------------------------------------------------------------------------------

def test_session_round_trip_keeps_cameras_frames_and_metadata(synthetic, session):
    assert list(session.cameras) == [f"cam{i}" for i in range(6)] and session.n_frames == 6
    assert session.gaps == [] and session.frame_rate == pytest.approx(120 / 8)
    np.testing.assert_allclose(session.capture_volume, synthetic.capture_volume, atol=1e-4)
    for cam, original in zip(session.cameras.values(), synthetic.cameras, strict=True):
        np.testing.assert_allclose(cam.K, original.K)
        np.testing.assert_allclose(cam.D, original.D)
        np.testing.assert_allclose(cam.rig_from_camera, original.rig_from_camera, atol=1e-9)
    img = session.image(2, "cam3")
    assert img.shape == (150, 200, 3) and img.dtype == np.uint8
    assert session.background("cam0").shape == (4, 150, 200, 3)


def test_the_file_opens_with_the_official_mcap_reader(synthetic):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    reader = make_reader(io.BytesIO(synthetic.mcap), decoder_factories=[DecoderFactory()])
    schemas = {s.name for s in reader.get_summary().schemas.values()}
    assert {"foxglove.CompressedImage", "foxglove.CameraCalibration", "foxglove.FrameTransform"} <= schemas
    topics = {c.topic for c in reader.get_summary().channels.values()}
    assert {"/tf", "/cameras/cam0/image", "/cameras/cam0/calibration", "/cameras/cam0/background"} <= topics
    meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["pdbv.session"]["units"] == "m"


def test_projection_matches_opencv_with_distortion(session):
    import cv2

    cam = session.cameras["cam1"]
    pts = np.random.default_rng(0).uniform(-1, 1, (500, 3)) + [0, 1, 0]
    ours, front = cam.project(pts)
    rot, t = cam.extrinsics()
    ref, _ = cv2.projectPoints(pts, cv2.Rodrigues(rot)[0], t, cam.K, cam.D)
    np.testing.assert_allclose(ours[front], ref.reshape(-1, 2)[front], atol=1e-6)


# -- bad files -------------------------------------------------------------------------------

def _rewrite(synthetic, **changes) -> bytes:
    """The synthetic session written again with some part changed."""
    cams = [dataclasses.replace(c) for c in synthetic.cameras]
    images = read_session(synthetic.mcap, "x")
    frames = [(int(1e9 + k * 1e9 / 15), {n: images.image(k, n) for n in images.cameras}) for k in range(images.n_frames)]
    background = {n: list(images.background(n)) for n in images.cameras}
    if "drop" in changes:
        frame, camera = changes["drop"]
        del frames[frame][1][camera]
    if "repeat_time" in changes:
        frames[2] = (frames[1][0], frames[2][1])
    if "resize" in changes:
        frames[3][1]["cam2"] = frames[3][1]["cam2"][:100]
    if "no_background" in changes:
        background["cam4"] = []
    return write_session(cams, frames, background, {"frame_rate": "15", "units": "m"})


def test_truncated_file_is_a_typed_error_naming_the_place(synthetic):
    with pytest.raises(SessionTruncatedError) as err:
        read_session(synthetic.mcap[: len(synthetic.mcap) // 2], "cut.mcap")
    assert "cut.mcap" in str(err.value) and "byte" in str(err.value)


def test_corrupt_chunk_fails_its_crc(synthetic):
    data = bytearray(synthetic.mcap)
    start = len(data) // 3
    data[start:start + 64] = bytes(64)  # zeros in the middle of a compressed chunk
    with pytest.raises((SessionCorruptError, SessionTruncatedError)) as err:
        read_session(bytes(data), "corrupt.mcap")
    assert "corrupt.mcap" in str(err.value)


def test_not_an_mcap_file():
    with pytest.raises(SessionCorruptError, match="magic"):
        read_session(b"BVH HIERARCHY\n" * 10, "motion.bvh")


def test_missing_calibration_is_named(synthetic):
    import cv2
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from mcap_protobuf.writer import Writer

    png = cv2.imencode(".png", np.zeros((12, 16, 3), np.uint8))[1].tobytes()
    buf = io.BytesIO()
    with Writer(buf) as w:
        w.write_message("/cameras/cam0/image", CompressedImage(data=png, format="png"), log_time=1, publish_time=1)
    with pytest.raises(MissingCalibrationError, match="cam0"):
        read_session(buf.getvalue(), "nocal.mcap")


def test_unknown_image_encoding_is_named():
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from mcap_protobuf.writer import Writer

    buf = io.BytesIO()
    with Writer(buf) as w:
        w.write_message("/cameras/cam0/image", CompressedImage(data=b"BM....", format="bmp"), log_time=5, publish_time=5)
    with pytest.raises(UnknownEncodingError, match=r"message 1 on /cameras/cam0/image.*'bmp'"):
        read_session(buf.getvalue(), "bmp.mcap")


def test_image_size_must_match_the_calibration(synthetic):
    with pytest.raises(SessionMismatchError, match=r"200x100.*200x150"):
        read_session(_rewrite(synthetic, resize=True), "sizes.mcap")


def test_time_stamps_must_not_repeat(synthetic):
    with pytest.raises(SessionMismatchError, match="does not increase"):
        read_session(_rewrite(synthetic, repeat_time=True), "times.mcap")


def test_missing_background_is_named(synthetic):
    with pytest.raises(MissingCalibrationError, match="cam4.*background"):
        read_session(_rewrite(synthetic, no_background=True), "bg.mcap")


def test_incomplete_frame_sets_are_reported_as_gaps(synthetic):
    s = read_session(_rewrite(synthetic, drop=(2, "cam5")), "gap.mcap")
    assert s.n_frames == 5 and len(s.gaps) == 1 and s.gaps[0]["missing"] == ["cam5"]


# -- OpenCV calibrations ---------------------------------------------------------------------

@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_opencv_calibration_converts(tmp_path, suffix):
    import cv2

    K = np.array([[500.0, 0, 320], [0, 505, 240], [0, 0, 1]])
    D = np.array([[-0.1, 0.02, 0.001, -0.002, 0.0]])
    rvec, tvec = np.array([[0.1], [-0.2], [0.05]]), np.array([[0.3], [-0.1], [2.5]])
    path = str(tmp_path / f"cam{suffix}")
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", D)
    fs.write("rvec", rvec)
    fs.write("tvec", tvec)
    fs.release()
    with open(path) as f:
        cam = calibration_from_opencv(f.read(), "front", source=path)
    assert (cam.width, cam.height, cam.distortion_model) == (640, 480, "plumb_bob")
    pts = np.random.default_rng(1).uniform(-0.5, 0.5, (100, 3))
    ref, _ = cv2.projectPoints(pts, rvec, tvec, K, D)
    ours, front = cam.project(pts)
    assert front.all()
    np.testing.assert_allclose(ours, ref.reshape(-1, 2), atol=1e-6)


def test_opencv_calibration_without_a_camera_matrix_is_named(tmp_path):
    with pytest.raises(MissingCalibrationError, match="camera_matrix"):
        calibration_from_opencv("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n", "c", "bad.yaml")


# -- silhouettes and carving -----------------------------------------------------------------

def _true_masks(synthetic, session, frame, rig=SMALL_RIG):
    """The body's pixels in every camera, ray-cast again without noise or background."""
    from pdbv.capture.synthetic import BodyRenderer

    return BodyRenderer(synthetic.body, list(session.cameras.values()), rig).masks(frame)


@pytest.mark.parametrize("method", ["statistical", "mog2"])
def test_background_subtraction_finds_the_body(synthetic, session, method):
    truth = _true_masks(synthetic, session, 3)
    params = SilhouetteParams(method=method)
    for name in ("cam0", "cam3"):
        model = BackgroundModel(params).fit(session.background(name))
        mask = model.transform(session.images(name, 3, 4))[0]
        iou = (mask & truth[name]).sum() / (mask | truth[name]).sum()
        assert iou > 0.85, (method, name, iou)


def test_carving_recovers_the_ground_truth(synthetic, session):
    grid = _grid(synthetic)
    table = build_lookup_table(grid, list(session.cameras.values()))
    truth = occupancy(synthetic.body, grid, 3)
    perfect = carve(_true_masks(synthetic, session, 3), table, 6)
    # Measured: 0.80 with 6 cameras at 200x150 on a 64^3 grid (the visual hull is larger
    # than the body); 0.0 would mean a wrong projection, 1.0 is out of reach.
    assert 0.72 < occupancy_iou(perfect, truth) < 0.98
    # Nothing of the body is carved away but voxels at its surface, where a 17 mm pixel
    # (200x150 at 3 m) decides (measured: 3.7%).
    assert (truth & ~perfect).sum() <= 0.05 * truth.sum()


def test_carving_fast_path_equals_counting_every_camera(synthetic, session):
    grid = _grid(synthetic, 40)
    table = build_lookup_table(grid, list(session.cameras.values()))
    masks = _true_masks(synthetic, session, 1)
    flat = [np.append(masks[c].ravel(), False) for c in table.cameras]
    counts = sum(f[p] for f, p in zip(flat, table.pixels, strict=True)).reshape(grid.shape)
    for t in (6, 5, 3):
        np.testing.assert_array_equal(carve(masks, table, t), counts >= t)


def test_rendering_and_carving_agree_on_lens_distortion():
    from pdbv.capture.synthetic import camera_rays, rig_cameras

    rig = dataclasses.replace(SMALL_RIG, fov=90.0, distortion=(-0.3, 0.08, 0.001, -0.002, 0.0))
    cam = rig_cameras(rig, np.zeros(3))[1]
    rays = camera_rays(cam)  # through the distortion, pixel by pixel
    points = cam.center + 3.0 * rays
    pixels, front = cam.project(points)
    v, u = np.divmod(np.arange(cam.width * cam.height), cam.width)
    assert front.all()
    np.testing.assert_allclose(pixels, np.stack([u, v], axis=1), atol=0.02)
    # ...and the distortion matters here: a pinhole model puts the corners pixels away.
    pinhole = dataclasses.replace(cam, D=np.zeros(0), distortion_model="")
    assert np.abs(pinhole.project(points)[0] - pixels).max() > 5.0


def test_volume_sequence_round_trip_and_ply(synthetic, tmp_path):
    import open3d as o3d

    from pdbv.capture import occupied_points, point_cloud_ply

    grid = _grid(synthetic, 32)
    occ = np.stack([occupancy(synthetic.body, grid, k) for k in range(3)])
    seq = VolumeSequence(grid, occ, np.arange(3), np.arange(3) / 15, 5)
    back = VolumeSequence.from_arrays(seq.to_arrays())
    np.testing.assert_array_equal(back.occupancy, occ)
    assert back.grid == grid and back.min_cameras == 5
    path = tmp_path / "f.ply"
    path.write_bytes(point_cloud_ply(occupied_points(occ[1], grid)))
    cloud = o3d.io.read_point_cloud(str(path))
    assert len(cloud.points) == occ[1].sum()


# -- the workflow ------------------------------------------------------------------------------

def test_session_ingest_capture_workflow_and_lookup_cache(tmp_path, synthetic):
    from conftest import run_pdbv

    from pdbv.catalog import Catalog
    from pdbv.workflows.codecs import codec

    catalog = tmp_path / "cat"
    path = tmp_path / "walk.mcap"
    path.write_bytes(synthetic.mcap)
    out = run_pdbv("ingest", path, "-d", "caps", "--workers", "1", catalog=catalog)
    assert "1 new" in out
    settings = ["--set", "table.resolution=64", "--set", "silhouettes.frames_per_task=4", "--set",
                "carve.min_cameras=6"]
    out = run_pdbv("run", "capture", "-d", "caps", "--workers", "2", *settings, catalog=catalog)
    # table, 2 batches each of silhouettes, carving, curves; assembly; motion; tracked motion
    assert "10 task(s) ran" in out
    with Catalog(catalog) as cat:
        seq = VolumeSequence.from_arrays(codec("volume-sequence").decode(cat.get_bytes("caps/walk.volumes.volumes")))
        assert list(seq.frames) == list(range(6)) and seq.min_cameras == 6
        ious = [occupancy_iou(seq.occupancy[k], occupancy(synthetic.body, seq.grid, k)) for k in range(6)]
        # Measured: about 0.79 per frame (6 cameras, 200x150, 64^3, real background subtraction).
        assert min(ious) > 0.7, ious
        for report in ("silhouettes_report", "volume_report"):
            assert cat.get_bytes(f"caps/walk.volumes.{report}")[:8] == b"\x89PNG\r\n\x1a\n"
        names = [p.name for p, _ in cat.parents("caps/walk.volumes.volumes")]
        assert "walk.mcap" in names
        curves = cat.sql("SELECT frame, kind FROM skeleton_curves WHERE _dataset = 'caps'").to_pandas()
        assert set(curves["frame"]) == set(range(6)) and (curves["kind"] == "root").sum() == 6
    # The lookup table is built once per (grid, calibration): another T reuses it.
    out = run_pdbv("run", "capture", "-d", "caps", "--workers", "2", *settings[:-1], "carve.min_cameras=5",
                   catalog=catalog)
    assert "7 task(s) ran, 3 cached" in out  # carving on: 2 batches, assembly, 2 curve batches, motion, tracked
    run_pdbv("export", "ply", "caps/walk.volumes.volumes", "--frame", "2", "-o", tmp_path / "v.ply", catalog=catalog)
    assert (tmp_path / "v.ply").stat().st_size > 100
    # The captured motion leaves as BVH, readable by pdbv and by bvhio.
    run_pdbv("export", "bvh", "caps/walk.captured", "-o", tmp_path / "captured.bvh", catalog=catalog)
    import bvhio

    from pdbv.ingest import load_bvh as read_motion

    captured = read_motion(tmp_path / "captured.bvh", units="m")
    assert captured.n_frames == 6 and captured.skeleton.names[0] == "root"
    assert len(bvhio.readAsBvh(str(tmp_path / "captured.bvh")).Root.layout()) == captured.skeleton.n_joints
    # The tracked motion: canonical joints in every frame, each frame's residual and flag queryable.
    run_pdbv("export", "bvh", "caps/walk.tracked.motion", "-o", tmp_path / "tracked.bvh", catalog=catalog)
    tracked = read_motion(tmp_path / "tracked.bvh", units="m")
    assert tracked.n_frames == 6 and {"pelvis", "left_knee", "right_wrist"} <= set(tracked.skeleton.names)
    with Catalog(catalog) as cat:
        rows = cat.sql("SELECT frame, residual_m, initialised FROM tracking_frames WHERE _dataset = 'caps' "
                       "ORDER BY frame").to_pandas()
        assert list(rows["frame"]) == list(range(6)) and rows["initialised"].sum() >= 1
        meta = cat.get("caps/walk.tracked.motion").metadata
        assert meta["tracked_frames"] + meta["initialised_frames"] == 6
        # The model's sizes as the tracking chose them, within the search's range.
        from pdbv.capture.tracking import VolumeTrackingParams, proportional_model

        params, height = VolumeTrackingParams(), meta["height_m"]
        arms = [proportional_model(height, arm_scale=a).arm_length for a in params.arm_scales]
        widths = [proportional_model(height, shoulder_scale=w).shoulder_width for w in params.shoulder_scales]
        assert min(arms) - 1e-9 <= meta["arm_length_m"] <= max(arms) + 1e-9
        assert min(widths) - 1e-9 <= meta["shoulder_width_m"] <= max(widths) + 1e-9
        trunks = [proportional_model(height, trunk_scale=t).trunk_length for t in (*params.trunk_scales, 1.0)]
        assert min(trunks) - 1e-9 <= meta["trunk_length_m"] <= max(trunks) + 1e-9
        assert cat.get_bytes("caps/walk.tracked.report")[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_session_ingest_stores_nothing(tmp_path, synthetic):
    from conftest import run_pdbv

    from pdbv.catalog import Catalog

    catalog = tmp_path / "cat"
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(synthetic.mcap[: len(synthetic.mcap) // 2])
    good = tmp_path / "good.mcap"
    good.write_bytes(synthetic.mcap)
    out = run_pdbv("ingest", bad, good, "-d", "caps", "--workers", "1", catalog=catalog, check=False, with_stderr=True)
    assert "SessionTruncatedError" in out and "cut.mcap" in out
    with Catalog(catalog) as cat:
        names = sorted(a.name for a in cat.ls("caps"))
        assert names == ["good.calibration", "good.mcap"]
        assert cat.gc(dry_run=True).unreferenced == []  # the cut file's bytes did not stay behind
        calib = json.loads(cat.get_bytes("caps/good.calibration"))
        assert len(calib["cameras"]) == 6 and calib["capture_volume"] is not None


def test_synthetic_session_stage_keeps_ground_truth(tmp_path):
    from conftest import run_pdbv

    from pdbv.catalog import Catalog

    catalog = tmp_path / "cat"
    run_pdbv("ingest", next(p for p in sample_paths() if p.stem == "131_01"), "-d", "walk", "--workers", "1",
             catalog=catalog)
    out = run_pdbv("capture", "synth", "walk/131_01.motion", "--cameras", "4", "--size", "120x90", "--frames", "3",
                   "--step", "10", "--distance", "4", "--height", "1.8", "-o", tmp_path / "s.mcap", "--workers", "1",
                   catalog=catalog)
    assert "4 cameras, 3 frames" in out
    session = read_session((tmp_path / "s.mcap").read_bytes(), "s.mcap")
    assert session.n_frames == 3 and list(session.cameras) == ["cam0", "cam1", "cam2", "cam3"]
    centres = np.array([c.center for c in session.cameras.values()])
    middle = session.capture_volume.mean(axis=0)
    np.testing.assert_allclose(centres[:, 1], 1.8)
    np.testing.assert_allclose(np.hypot(*(centres[:, [0, 2]] - middle[[0, 2]]).T), 4.0, atol=1e-3)
    with Catalog(catalog) as cat:
        joints = cat.read_table("walk/131_01.synth.truth_joints").to_pandas()
        assert set(joints["frame"]) == {0, 1, 2} and {"left_wrist", "right_ankle"} <= set(joints["joint"])
        assert cat.get("walk/131_01.synth.session").kind == "capture-session"


def test_camera_dict_round_trip():
    cam = Camera("c", 64, 48, np.diag([50.0, 50.0, 1.0]), [0.1, 0, 0, 0, 0], "plumb_bob")
    assert Camera.from_dict(json.loads(json.dumps(cam.to_dict()))).to_dict() == cam.to_dict()


def test_capture_pack_from_image_folders_and_opencv_calibrations(tmp_path, session):
    import cv2
    from conftest import run_pdbv

    args = []
    for name, cam in list(session.cameras.items())[:3]:
        rot, t = cam.extrinsics()
        path = str(tmp_path / f"{name}.yaml")
        fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", cam.width)
        fs.write("image_height", cam.height)
        fs.write("camera_matrix", cam.K)
        fs.write("distortion_coefficients", cam.D.reshape(1, -1))
        fs.write("rvec", cv2.Rodrigues(rot)[0])
        fs.write("tvec", t.reshape(3, 1))
        fs.release()
        for folder, images in (("frames", session.images(name)), ("bg", session.background(name))):
            (tmp_path / folder / name).mkdir(parents=True)
            for k, img in enumerate(images):
                cv2.imwrite(str(tmp_path / folder / name / f"{k:04d}.png"), img[:, :, ::-1])
        args += ["--camera", f"{name}={path}:{tmp_path / 'frames' / name}", "--background", f"{name}={tmp_path / 'bg' / name}"]
    out = run_pdbv("capture", "pack", *args, "--frame-rate", "15", "-o", tmp_path / "packed.mcap", catalog=tmp_path / "c")
    assert "3 cameras, 6 frames" in out
    packed = read_session((tmp_path / "packed.mcap").read_bytes(), "packed.mcap")
    assert packed.n_frames == 6 and packed.frame_rate == 15
    for name in packed.cameras:
        np.testing.assert_allclose(packed.cameras[name].rig_from_camera, session.cameras[name].rig_from_camera, atol=1e-9)
        np.testing.assert_array_equal(packed.image(4, name), session.image(4, name))  # PNG: lossless


def test_body_limbs_and_tips_of_a_cmu_take():
    from pdbv.capture import capsule_body
    from pdbv.capture.body import limb_capsules, limb_tips, limbs_touching

    motion = _walk(frames=4)
    tips = limb_tips(motion)
    assert set(tips) == {"head", "left_wrist", "right_wrist", "left_ankle", "right_ankle"}
    pos = motion.joint_positions()
    assert np.all(tips["head"][:, 1] > pos[:, :, 1].max(axis=1) - 0.01)  # the crown tops every joint
    body = capsule_body(motion)
    assert all(caps for caps in limb_capsules(motion, body).values())
    assert limbs_touching(motion).shape == (4,)


@pytest.mark.skipif(not (SHARED := __import__("conftest").SHARED_DATA).exists(), reason="no shared data")
def test_bandai_root_translation_is_not_a_bone():
    from pdbv.capture import capsule_body

    motion = load_bvh(SHARED / "bandai-namco-1" / "dataset-1_kick_normal_001.bvh")
    body = capsule_body(motion)
    # Hips hangs from joint_Root on the floor by the root translation: no pole between them.
    assert "Hips" not in body.names and "Spine" in body.names


def _session_with_payloads(payloads: dict) -> bytes:
    """A one-camera session written message by message (valid CRCs), with given raw payloads."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from google.protobuf import descriptor_pb2
    from mcap.well_known import MessageEncoding, SchemaEncoding
    from mcap.writer import Writer

    def descriptor_set(cls) -> bytes:
        fset, seen = descriptor_pb2.FileDescriptorSet(), set()

        def add(fd):
            if fd.name not in seen:
                seen.add(fd.name)
                for dep in fd.dependencies:
                    add(dep)
                proto = descriptor_pb2.FileDescriptorProto()
                fd.CopyToProto(proto)
                fset.file.append(proto)

        add(cls.DESCRIPTOR.file)
        return fset.SerializeToString()

    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    schemas = {cls: w.register_schema(name=cls.DESCRIPTOR.full_name, encoding=SchemaEncoding.Protobuf,
                                      data=descriptor_set(cls)) for cls in (CompressedImage, CameraCalibration, FrameTransform)}
    for t, (topic, cls) in enumerate([("/tf", FrameTransform), ("/cameras/c0/calibration", CameraCalibration),
                                      ("/cameras/c0/background", CompressedImage), ("/cameras/c0/image", CompressedImage)]):
        channel = w.register_channel(topic=topic, message_encoding=MessageEncoding.Protobuf, schema_id=schemas[cls])
        for k, payload in enumerate(payloads[topic]):
            w.add_message(channel_id=channel, log_time=10 * t + k, publish_time=10 * t + k, data=payload)
    w.finish()
    return buf.getvalue()


def test_hostile_messages_with_valid_crcs_raise_only_typed_errors():
    import cv2
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion

    from pdbv.ingest import SessionError

    png = cv2.imencode(".png", np.zeros((6, 8, 3), np.uint8))[1].tobytes()
    good = {"/tf": [FrameTransform(parent_frame_id="rig", child_frame_id="c0", rotation=Quaternion(w=1.0))
                    .SerializeToString()],
            "/cameras/c0/calibration": [CameraCalibration(frame_id="c0", width=8, height=6, distortion_model="plumb_bob",
                                                          D=[0.1, 0, 0, 0, 0], K=[5, 0, 4, 0, 5, 3, 0, 0, 1])
                                        .SerializeToString()],
            "/cameras/c0/background": [CompressedImage(format="png", data=png).SerializeToString()],
            "/cameras/c0/image": [CompressedImage(format="png", data=png).SerializeToString()] * 2}
    assert read_session(_session_with_payloads(good), "good.mcap").n_frames == 2
    rng = np.random.default_rng(1)
    outcomes = {"read": 0, "typed": 0}
    for _ in range(300):
        case = {k: list(v) for k, v in good.items()}
        topic = list(case)[rng.integers(len(case))]
        raw = bytearray(case[topic][0])
        for _ in range(rng.integers(1, 6)):
            raw[rng.integers(len(raw))] = rng.integers(256)
        case[topic][0] = bytes(raw) if rng.random() < 0.7 else bytes(rng.integers(0, 256, 40, dtype=np.uint8))
        try:
            session = read_session(_session_with_payloads(case), "hostile.mcap")
            [session.image(k, "c0") for k in range(session.n_frames)]
            session.background("c0")
            outcomes["read"] += 1
        except SessionError as exc:
            assert "hostile.mcap" in str(exc)
            outcomes["typed"] += 1
    assert outcomes["typed"] > 100 and sum(outcomes.values()) == 300


def test_mutated_session_files_raise_only_typed_errors():
    from pdbv.ingest import SessionError

    tiny = render_session(_walk(frames=3), dataclasses.replace(SMALL_RIG, n_cameras=2, width=40, height=30,
                                                               background_frames=2, image_format="png")).mcap
    rng = np.random.default_rng(0)
    typed = 0
    for _ in range(300):
        b = bytearray(tiny)
        kind = rng.integers(4)
        if kind == 0:  # flipped bytes
            for _ in range(rng.integers(1, 8)):
                b[rng.integers(len(b))] = rng.integers(256)
        elif kind == 1:  # cut short
            b = b[: rng.integers(len(b))]
        elif kind == 2:  # bytes inserted
            p = rng.integers(len(b))
            b[p:p] = bytes(rng.integers(0, 256, rng.integers(1, 64), dtype=np.uint8))
        else:  # bytes removed
            p = rng.integers(len(b))
            del b[p:p + rng.integers(1, 64)]
        try:
            session = read_session(bytes(b), "mutated.mcap")
            for c in session.cameras:
                session.images(c)
                session.background(c)
        except SessionError as exc:
            assert str(exc).startswith("mutated.mcap")
            typed += 1
    assert typed > 250  # measured: 2,979 of 3,000 in a longer run; none untyped


def test_default_rig_gives_every_camera_its_own_line_of_sight():
    from pdbv.capture.synthetic import rig_cameras

    def lines(rig):
        # Horizontal viewing directions, folded so a camera and the one facing it coincide.
        az = [np.degrees(np.arctan2(c.center[2], c.center[0])) % 180.0 for c in rig_cameras(rig, np.zeros(3))]
        return np.unique(np.round(az, 6))

    assert len(lines(SyntheticRig())) == 8
    np.testing.assert_allclose(np.diff(lines(SyntheticRig())), 22.5)
    # Evenly spaced cameras stand in four facing pairs.
    assert len(lines(SyntheticRig(distinct_lines=False))) == 4


def test_capsules_taper_like_limbs_and_occupancy_follows_the_cone():
    from pdbv.capture.body import CapsuleBody, capsule_body

    body = capsule_body(_walk())
    thigh = body.names.index("LeftKnee")  # the capsule from the hip to the knee
    assert body.radii[thigh] > body.end_radii[thigh] > 0.05
    cone = CapsuleBody(["cone"], np.array([[[0.0, 0.0, 0.0]]]), np.array([[[1.0, 0.0, 0.0]]]), np.array([0.2]),
                       np.array([0.05]))
    grid = VoxelGrid(origin=(-0.305, -0.305, -0.005), voxel_size=0.01, shape=(140, 61, 1))
    occ = occupancy(cone, grid, 0)

    def inside(x, y):
        i, j = np.floor((np.array([x, y]) - np.array(grid.origin[:2])) / grid.voxel_size).astype(int)
        return bool(occ[i, j, 0])

    assert inside(0.5, 0.12) and not inside(0.5, 0.14)   # radius 0.125 half way
    assert not inside(0.9, 0.08)                          # 0.065 near the thin end
    assert inside(-0.19, 0.0) and inside(1.04, 0.0) and not inside(1.07, 0.0)  # the two end spheres


def test_capture_synth_help_states_the_rigs_own_defaults():
    import click

    from pdbv.workflows.cli.capture import capture_synth

    ctx = click.Context(capture_synth)  # the defaults are read from the stage when the command runs
    default = {p.name: p.get_default(ctx) for p in capture_synth.params}
    assert default["distance"] == SyntheticRig.distance and SyntheticRig.cover_path
    assert default["camera_height"] == SyntheticRig.camera_height == SyntheticRig.high_camera_height
    assert default["n_cameras"] == SyntheticRig.n_cameras and default["seed"] == SyntheticRig.seed
    assert default["size"] == f"{SyntheticRig.width}x{SyntheticRig.height}"
    assert all(p.show_default for p in capture_synth.params if p.name in ("distance", "camera_height", "size"))
