"""Relative localization of body-worn sensors from pairwise readings (seed appendix A.2)."""

from __future__ import annotations

import numpy as np
import pytest

from pdbv.capture.errors import CaptureError
from pdbv.capture.sensors import (
    SensorLocalizationParams,
    SensorReadingParams,
    alignment_errors,
    body_sensor_positions,
    calibrate_gains,
    calibrate_sensors,
    join_pieces,
    localize,
    localize_sequence,
    procrustes,
    significant_motes,
    simulate_readings,
    symmetrize,
    upright_tracks,
)
from pdbv.derive.isomap import classical_mds


def hexagon() -> np.ndarray:
    angles = np.arange(6) * np.pi / 3
    return np.vstack([[0.0, 0.0], np.c_[np.cos(angles), np.sin(angles)]])


def true_distances(P: np.ndarray) -> np.ndarray:
    return np.linalg.norm(P[:, None] - P[None], axis=-1)


def test_the_seeds_hexagon_read_asymmetrically_is_recovered_in_2d_where_naive_mds_is_distorted():
    P = hexagon()
    D = true_distances(P)
    # Two bad radios: what they transmit reads 60% farther than it is (seed A.2: inaccurate
    # readings produce larger distances); what they receive is right.
    D[[2, 5], :] *= 1.6
    np.fill_diagonal(D, np.nan)
    naive = np.nan_to_num(0.5 * (D + D.T))
    Y_naive = classical_mds(naive, 3)[0]
    assert procrustes(Y_naive[:, :2], P, scale=True)[1] > 0.05  # the bad pairs bend it
    Y, info = localize(D, SensorLocalizationParams(n_components=2, d_eps=0.05))
    assert procrustes(Y, P, scale=True)[1] < 1e-6
    # the bad radios agree with nobody, so they are not landmarks
    assert set(info["landmarks"].tolist()) == {0, 1, 3, 4, 6}
    # with shortest paths over each mote's 5 nearest, too
    Y5, _ = localize(D, SensorLocalizationParams(n_components=2, n_neighbors=5, d_eps=0.05))
    assert procrustes(Y5, P, scale=True)[1] < 1e-6


def test_symmetry_takes_the_smaller_reading_and_counts_agreeing_pairs():
    D = np.array([[np.nan, 1.0, 2.0], [1.02, np.nan, np.nan], [2.5, 1.5, np.nan]])
    Ds, symmetric = symmetrize(D, 0.05)
    assert Ds[0, 2] == Ds[2, 0] == 2.0 and Ds[1, 2] == 1.5  # one direction heard is enough
    assert symmetric[0, 1] and not symmetric[0, 2] and not symmetric[1, 2]
    assert significant_motes(symmetric).tolist() == [0, 1]  # ceil(2 / 2) = 1 symmetric partner
    averaged, _ = symmetrize(D, 0.05, average_symmetric=True)
    assert averaged[0, 1] == pytest.approx(1.01)


def test_noise_and_dropout_degrade_gracefully():
    rng = np.random.default_rng(3)
    P = rng.uniform(-0.5, 0.5, (20, 3)) * np.array([0.6, 1.8, 0.4])
    errors = []
    for noise, dropout in ((0.0, 0.0), (0.01, 0.0), (0.03, 0.0), (0.01, 0.3)):
        R = simulate_readings(P, SensorReadingParams(noise_m=noise, asymmetry=0.0, dropout=dropout), 1)
        errors.append(procrustes(localize(R)[0], P, scale=True)[1])
    assert errors[0] < 1e-9
    assert errors[1] < 0.02 < errors[2] < 0.08
    assert errors[3] < 0.03  # 30% of readings lost: 9% of pairs never read, placed by the others
    # a range too short for the far pairs leaves the graph in pieces, which are linked
    R = simulate_readings(P, SensorReadingParams(noise_m=0.0, asymmetry=0.0, max_range=0.6), 1)
    Y, info = localize(R, SensorLocalizationParams(n_neighbors=3))
    assert np.isfinite(Y).all()


def test_a_collinear_layout_localizes_on_a_line():
    P = np.c_[np.linspace(0, 1.5, 8), np.zeros(8)]
    D = true_distances(P)
    np.fill_diagonal(D, np.nan)
    Y, _ = localize(D, SensorLocalizationParams(n_components=2))
    assert procrustes(Y, P, scale=True)[1] < 1e-6
    assert np.ptp(Y[:, 1]) < 1e-6  # nothing to put off the line


def test_a_sequence_comes_out_as_consistent_tracks():
    t = np.linspace(0, 1, 12)[:, None, None]
    base = np.random.default_rng(4).uniform(-0.5, 0.5, (10, 3))
    # the body turns and a limb swings: each frame is localized alone, then aligned
    angle = 0.6 * t[..., 0]
    rot = np.stack([np.cos(angle), -np.sin(angle), np.sin(angle), np.cos(angle)], -1).reshape(12, 1, 2, 2)
    P = np.repeat(base[None], 12, axis=0)
    P[:, :, :2] = (rot @ P[:, :, :2, None])[..., 0]
    P[:, 0] += np.c_[0.3 * t[:, 0], np.zeros((12, 2))]
    R = simulate_readings(P, SensorReadingParams(noise_m=0.0, asymmetry=0.0))
    tracks = localize_sequence(R)
    assert tracks.shape == (12, 10, 3)
    # consecutive frames agree without realigning (no flips between them), and each frame is the truth's shape
    step = np.linalg.norm(np.diff(tracks, axis=0), axis=-1).max()
    assert step < 0.1
    assert max(procrustes(tracks[k], P[k])[1] for k in range(12)) < 1e-6


def test_gains_calibrated_over_a_take_make_each_pair_agree():
    rng = np.random.default_rng(6)
    P = rng.uniform(-0.5, 0.5, (6, 15, 3))
    R = simulate_readings(P, SensorReadingParams(noise_m=0.0, asymmetry=0.2))
    corrected, a = calibrate_gains(R)
    assert np.nanmax(np.abs(R - np.transpose(R, (0, 2, 1)))) > 0.05
    # without noise, what is left after the transmit-minus-receive gains is symmetric
    assert np.nanmax(np.abs(corrected - np.transpose(corrected, (0, 2, 1)))) < 1e-9
    assert a.mean() == pytest.approx(0.0, abs=1e-12) and np.ptp(a) > 0.05


def test_gain_sums_fitted_with_the_geometry_leave_noise_free_readings_exact():
    rng = np.random.default_rng(11)
    P = rng.uniform(-0.5, 0.5, (10, 16, 3))
    R = simulate_readings(P, SensorReadingParams(noise_m=0.0, asymmetry=0.2), 3)
    d = np.linalg.norm(P[:, :, None] - P[:, None], axis=-1)
    # the truth: a pair's two readings multiply to d^2 exp(2 (b_i + b_j))
    i, j = np.triu_indices(16, 1)
    both = 0.5 * (np.log(R[0, i, j]) + np.log(R[0, j, i])) - np.log(d[0, i, j])
    A = np.zeros((len(i), 16))
    A[np.arange(len(i)), i] = A[np.arange(len(i)), j] = 1.0
    truth = np.linalg.lstsq(A, both, rcond=None)[0]
    calibration = calibrate_sensors(R)
    assert np.ptp(truth) > 0.05
    assert np.allclose(calibration.gain_sum, truth - truth.mean(), atol=1e-4)

    def error(tracks):
        return max(procrustes(tracks[t], P[t], scale=True)[1] for t in range(len(P)))

    assert error(localize_sequence(R)) < 1e-4
    # the ratios alone leave the sums in: a few per cent of every distance
    assert error(localize_sequence(R, SensorLocalizationParams(calibrate_scales=False))) > 0.005
    # too few motes for the sums to show (16 is plenty; 6 in 3-D is not): left at zero
    assert not calibrate_sensors(R[:, :6, :6]).gain_sum.any()


def test_the_defaults_localize_better_than_the_seeds_configuration_where_gains_err_both_ways():
    rng = np.random.default_rng(7)
    P = rng.uniform(-0.5, 0.5, (8, 20, 3)) * np.array([0.6, 1.8, 0.4])
    R = simulate_readings(P, SensorReadingParams(noise_m=0.02, asymmetry=0.1, dropout=0.1), 2)
    seed = SensorLocalizationParams(impute_iterations=0, refine_iterations=0, calibrate_gains=False)

    def error(tracks):
        return np.mean([procrustes(tracks[t], P[t], scale=True)[1] for t in range(len(P))])

    ours, theirs = error(localize_sequence(R)), error(localize_sequence(R, seed))
    assert ours < 0.5 * theirs and ours < 0.05


def rigid_error(A: np.ndarray, B: np.ndarray) -> float:
    """Mean distance of the points A (..., 3) to B after one rotation and translation (no
    reflection) of them all."""
    a, b = A.reshape(-1, 3), B.reshape(-1, 3)
    a0, b0 = a - a.mean(0), b - b.mean(0)
    U, _, Vt = np.linalg.svd(a0.T @ b0)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return float(np.linalg.norm(a0 @ U @ D @ Vt - b0, axis=1).mean())


def test_pieces_localized_apart_join_into_one_take():
    rng = np.random.default_rng(12)
    base = rng.uniform(-0.5, 0.5, (12, 3))
    P = base[None] + 0.05 * np.cumsum(rng.normal(size=(10, 12, 3)), axis=0)
    R = simulate_readings(P, SensorReadingParams(noise_m=0.0, asymmetry=0.1), 1)
    calibration = calibrate_sensors(R)
    whole = localize_sequence(R, calibration=calibration)
    joined = join_pieces([localize_sequence(R[a:b], calibration=calibration) for a, b in ((0, 4), (4, 5), (5, 10))])
    assert joined.shape == whole.shape
    # one rigid motion (or reflection) of the whole take apart
    assert min(rigid_error(joined, whole), rigid_error(joined * [1, 1, -1], whole)) < 1e-6


def real_joints():
    from pdbv.ingest import canonical_joint_positions, load_bvh
    from pdbv.ingest.samples import sample_paths

    joints = canonical_joint_positions(load_bvh(sorted(sample_paths())[0]))
    return {k: v[::10] for k, v in joints.items()}


def test_upright_tracks_stand_a_turned_body_up_and_undo_its_mirror_image():
    from scipy.spatial.transform import Rotation

    joints = real_joints()
    names = sorted(joints)
    X = np.stack([joints[n] for n in names], axis=1)  # (T, N, 3), Y up
    turn = Rotation.from_rotvec([0.7, -1.9, 2.3]).as_matrix()
    for mirror in (False, True):
        moved = X @ turn.T * ([1, 1, -1] if mirror else 1) + [0.3, -2.0, 5.0]
        U, info = upright_tracks(moved, names)
        assert info == {"mirrored": mirror, "facing_known": True}
        assert rigid_error(U, X) < 1e-6  # the same body, not its mirror image
        assert U[..., 1].min() == pytest.approx(0.0, abs=1e-9)
        up = U[:, names.index("neck")] - U[:, names.index("pelvis")]
        assert np.mean(up[:, 1] / np.linalg.norm(up, axis=1)) > 0.9
    with pytest.raises(CaptureError, match="which way the body stands"):
        upright_tracks(X[:, :3], ["m0", "m1", "m2"])


def test_a_motion_from_motes_on_joints_reproduces_them():
    from pdbv.capture.sensors import motion_from_sensor_tracks
    from pdbv.ingest import canonical_joint_positions

    joints = real_joints()
    names = sorted(joints)
    X = np.stack([joints[n] for n in names], axis=1)
    motion, covered = motion_from_sensor_tracks(X, names, 12.0)
    assert {"pelvis", "left_wrist", "right_knee", "head", "left_ankle_end"} <= set(covered)
    back = canonical_joint_positions(motion)
    for j in ("pelvis", "chest", "left_wrist", "right_elbow", "right_ankle"):
        # the source's bones keep their lengths, so each joint lands where its mote is
        assert np.abs(back[j] - joints[j]).max() < 1e-6, j
    # CMU's neck reaches the head through two joints, so that distance bends a little
    assert np.abs(back["head"] - joints["head"]).max() < 0.005
    with pytest.raises(CaptureError, match="pelvis"):
        motion_from_sensor_tracks(X, [n if n != "pelvis" else "hips" for n in names], 12.0)


def test_frames_with_pairs_out_of_range_start_from_the_frame_before_too():
    joints = real_joints()
    X, _ = body_sensor_positions({k: v[:40] for k, v in joints.items()}, 20)
    R = simulate_readings(X, SensorReadingParams(max_range=0.9), 1)
    assert np.isnan(R[:, ~np.eye(20, dtype=bool)]).mean() > 0.1  # the far pairs are not heard
    calibration = calibrate_sensors(R)
    corrected = calibration.apply(R)
    alone = np.stack([localize(frame, calibrated=True)[0] for frame in corrected])
    in_order = localize_sequence(R, calibration=calibration)
    # a body known by its near pairs only bends where nothing holds it; its last pose does
    assert alignment_errors(in_order, X).mean() < 0.8 * alignment_errors(alone, X).mean()


def test_procrustes_undoes_a_reflection():
    P = np.random.default_rng(5).normal(size=(9, 3))
    mirrored = P * np.array([-1.0, 1.0, 1.0]) + 2.0
    assert procrustes(mirrored, P)[1] < 1e-9


def test_malformed_readings_raise_typed_errors():
    with pytest.raises(CaptureError, match="square"):
        localize(np.zeros((3, 4)))
    with pytest.raises(CaptureError, match="at least 3"):
        localize(np.zeros((2, 2)))
    with pytest.raises(CaptureError, match="negative"):
        localize(np.array([[0, -1.0, 1], [1, 0, 1], [1, 1, 0]]))
    with pytest.raises(CaptureError, match="infinite"):
        localize(np.array([[0, np.inf, 1], [1, 0, 1], [1, 1, 0]]))
    with pytest.raises(CaptureError, match="frame 1"):
        localize_sequence(np.stack([np.ones((4, 4)), -np.ones((4, 4))]))
    with pytest.raises(CaptureError, match="dropout"):
        simulate_readings(np.zeros((4, 3)), SensorReadingParams(dropout=1.0))


def test_a_sensor_session_round_trips_through_parquet_and_is_queryable(tmp_path):
    import duckdb

    from pdbv.ingest import SensorSession, read_sensor_session, write_sensor_session

    P = np.random.default_rng(8).uniform(-0.5, 0.5, (4, 5, 3))
    R = simulate_readings(P, SensorReadingParams(dropout=0.2))
    path = tmp_path / "s.sensors.parquet"
    write_sensor_session(SensorSession(R, [f"m{k}" for k in range(5)], 30.0, P), path)
    back = read_sensor_session(path)
    assert back.sensors == [f"m{k}" for k in range(5)] and back.frame_rate == 30.0
    assert np.allclose(back.readings, R.astype(np.float32), equal_nan=True, atol=1e-6)
    assert np.allclose(back.truth, P, atol=1e-6)
    lost = duckdb.sql(f"SELECT count(*) FROM '{path}' WHERE distance IS NULL").fetchall()[0][0]
    assert lost == int(np.isnan(R).sum() - 4 * 5)  # the diagonal is not stored


def test_a_sensor_session_reads_a_range_of_frames_and_its_header_alone(tmp_path):
    import json

    import pyarrow.parquet as pq

    from pdbv.ingest import SensorSession, write_sensor_session
    from pdbv.ingest.sensor_session import (
        META_KEY,
        TRUTH_KEY,
        sensor_session_from_table,
        sensor_session_header,
    )

    P = np.random.default_rng(3).uniform(-0.5, 0.5, (6, 5, 3))
    R = simulate_readings(P, SensorReadingParams(dropout=0.2))
    path = tmp_path / "s.sensors.parquet"
    write_sensor_session(SensorSession(R, [f"m{k}" for k in range(5)], 30.0, P), path)
    table = pq.read_table(path)
    part = sensor_session_from_table(table, "s", frames=(2, 5))
    assert np.allclose(part.readings, R[2:5].astype(np.float32), equal_nan=True, atol=1e-6)
    assert np.allclose(part.truth, P[2:5], atol=1e-6)
    assert sensor_session_from_table(table, "s", with_truth=False).truth is None
    names, rate, truth = sensor_session_header(table, "s", with_truth=True)
    assert names == [f"m{k}" for k in range(5)] and rate == 30.0 and np.allclose(truth, P, atol=1e-6)
    # the first files kept the truth inside the session's own key: still read
    meta = json.loads(table.schema.metadata[META_KEY])
    meta["truth"] = json.loads(table.schema.metadata[TRUTH_KEY])
    old = table.replace_schema_metadata({META_KEY: json.dumps(meta).encode()})
    assert np.allclose(sensor_session_from_table(old, "s").truth, P, atol=1e-6)


def test_malformed_sensor_sessions_name_the_file_and_row(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from pdbv.ingest import SensorSession, SensorSessionError, read_sensor_session
    from pdbv.ingest.sensor_session import sensor_session_table

    good = sensor_session_table(SensorSession(np.ones((2, 3, 3)), ["a", "b", "c"], 10.0))

    def write(table, name):
        path = tmp_path / name
        pq.write_table(table, path)
        return path

    def with_column(name, values, kind):
        return good.set_column(good.column_names.index(name), name, pa.array(values, kind))

    cases = [
        (good.replace_schema_metadata({}), "not a pdbv sensor session"),
        (good.replace_schema_metadata({b"pdbv.sensor_session": b'{"format": 9}'}), "format 9"),
        (with_column("sender", [0, 0, 1, 1, 2, 7] * 2, pa.int16()), "row 6: sender 7"),
        (with_column("receiver", [0, 2, 0, 2, 0, 1] * 2, pa.int16()), "row 1: a mote reading itself"),
        (with_column("distance", [1.0, 1, 1, -2, 1, 1] * 2, pa.float32()), "row 4: distance -2"),
        (with_column("frame", [0] * 6 + [2] * 6, pa.int32()), "frame 1 has no readings"),
        (with_column("frame", [0] * 12, pa.int32()), "row 7: frame 0, 0 -> 1 read twice"),
        (good.drop(["distance"]), "no column 'distance'"),
    ]
    for k, (table, message) in enumerate(cases):
        path = write(table, f"bad{k}.parquet")
        with pytest.raises(SensorSessionError, match=message) as info:
            read_sensor_session(path)
        assert str(path) in str(info.value)
    truncated = tmp_path / "cut.parquet"
    truncated.write_bytes(write(good, "whole.parquet").read_bytes()[:100])
    with pytest.raises(SensorSessionError, match="not a readable Parquet file"):
        read_sensor_session(truncated)


def test_pdbv_capture_sensors_synth_stores_a_session_that_localizes(tmp_path):
    import json

    from conftest import run_pdbv

    from pdbv.ingest import read_sensor_session
    from pdbv.ingest.samples import sample_paths

    catalog = tmp_path / "cat"
    run_pdbv("ingest", sorted(sample_paths())[0], "-d", "s", catalog=catalog)
    name = sorted(sample_paths())[0].stem
    out = tmp_path / "walk.sensors.parquet"
    text = run_pdbv("capture", "sensors", "synth", f"s/{name}.motion", "--frames", "8", "--dropout", "0.1",
                    "-o", out, catalog=catalog)
    assert f"session s/{name}.sensors@1: 20 motes, 8 frames" in text
    session = read_sensor_session(out)
    assert session.readings.shape == (8, 20, 20) and session.truth.shape == (8, 20, 3)
    tracks = localize_sequence(session.readings)
    assert np.mean([procrustes(tracks[t], session.truth[t], scale=True)[1] for t in range(8)]) < 0.1
    lost = json.loads(run_pdbv("catalog", "query", "SELECT count(*) AS n FROM sensor_session WHERE distance IS NULL",
                               "--json", catalog=catalog))
    assert lost[0]["n"] == int(np.isnan(session.readings).sum() - 8 * 20) > 0

    # the capture-sensors workflow, in three dask tasks of frames
    text = run_pdbv("capture", "sensors", "localize", f"s/{name}.sensors", "--frames-per-task", "3", catalog=catalog)
    assert f"tracks s/{name}.tracks.table@1: 20 motes, 8 frames" in text and f"motion s/{name}.sensed@1" in text
    error = float(text.split("error to the truth ")[1].split(" cm")[0])
    assert error < 5.0  # 8 frames of about one pose (67 ms at 120 fps); benchmarks/ measures accuracy
    rows = json.loads(run_pdbv("catalog", "query", "SELECT count(*) AS n, count(DISTINCT frame) AS f, "
                               "max(error_m) AS e FROM sensor_tracks", "--json", catalog=catalog))
    assert rows[0]["n"] == 160 and rows[0]["f"] == 8 and rows[0]["e"] < 0.05
    bvh = tmp_path / "sensed.bvh"
    run_pdbv("export", "bvh", f"s/{name}.sensed", "-o", bvh, catalog=catalog)
    from pdbv.ingest import canonical_joint_positions, load_bvh

    sensed = canonical_joint_positions(load_bvh(bvh))
    assert {"pelvis", "left_wrist", "right_ankle"} <= set(sensed) and len(sensed["pelvis"]) == 8
    failed = run_pdbv("capture", "sensors", "localize", f"s/{name}.motion", catalog=catalog, check=False,
                      with_stderr=True)
    assert "is a motion, not a sensor session's readings" in failed


def test_pdbv_ingest_takes_a_sensor_session_and_refuses_a_bad_one_without_a_trace(tmp_path):
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq
    from conftest import run_pdbv

    from pdbv.ingest import SensorSession, write_sensor_session
    from pdbv.ingest.sensor_session import sensor_session_table

    P = np.random.default_rng(9).uniform(-0.5, 0.5, (3, 6, 3))
    good = tmp_path / "mote-walk.sensors.parquet"
    write_sensor_session(SensorSession(simulate_readings(P), [f"m{k}" for k in range(6)], 20.0), good)
    catalog = tmp_path / "cat"
    text = run_pdbv("ingest", good, "-d", "motes", catalog=catalog)
    assert "1 new" in text
    frames = json.loads(run_pdbv("catalog", "query", "SELECT count(DISTINCT frame) AS n FROM sensor_session",
                                 "--json", catalog=catalog))
    assert frames == [{"n": 3}]
    # motes named for no joint: tracks, and no motion, said as such
    text = run_pdbv("capture", "sensors", "localize", "motes/mote-walk.sensors.readings", catalog=catalog,
                    with_stderr=True)
    assert "tracks motes/mote-walk.sensors.tracks.table@1: 6 motes, 3 frames" in text
    assert "no motion: CaptureError: no mote on the pelvis" in text
    table = sensor_session_table(SensorSession(simulate_readings(P), [f"m{k}" for k in range(6)], 20.0))
    table = table.set_column(1, "sender", pa.array(np.full(table.num_rows, 9, np.int16), pa.int16()))
    bad = tmp_path / "broken.sensors.parquet"
    pq.write_table(table, bad)
    before = run_pdbv("catalog", "ls", "motes", catalog=catalog)
    failed = run_pdbv("ingest", bad, "-d", "motes", catalog=catalog, check=False, with_stderr=True)
    assert "broken.sensors.parquet" in failed and "row 1: sender 9 is not one of the 6 sensors" in failed
    assert run_pdbv("catalog", "ls", "motes", catalog=catalog) == before
