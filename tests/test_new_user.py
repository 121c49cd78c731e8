"""Defects a new user hit following the README (issue "Defects a new user hits"), each
reproduced at its mechanism: real files, SQLite, dask and the CLI."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from pdbv.catalog import ArtifactSpec, Catalog
from pdbv.ingest import (
    Motion,
    NormalizeParams,
    bvh_to_motion,
    deepmimic_clips,
    format_bvh,
    load_bvh,
    motion_to_bvh,
    normalize,
    parse_bvh,
    read_deepmimic,
)
from pdbv.ingest.motion import Skeleton
from pdbv.ingest.normalize import preset_joints
from pdbv.ingest.samples import sample_paths
from pdbv.workflows import WorkflowError
from pdbv.workflows.runner import dataset_items


# 1. --canonical then the demo workflow: the body preset on canonical names
@pytest.mark.parametrize("take", ["131_01", "cmu_002_01"])
def test_body_preset_finds_joints_after_canonical_renaming(take):
    motion = load_bvh(next(p for p in sample_paths() if p.stem == take))
    renamed = normalize(motion, NormalizeParams(dofs="body", canonical=True, frame_rate=30))
    joints = preset_joints(renamed.skeleton, "body", renamed.metadata)
    assert len(joints) >= 15 and "left_shoulder" in joints and "pelvis" in joints
    from pdbv.ingest import feature_view

    assert feature_view(renamed, joints=joints, include_root=False).values.shape[1] == 3 * (len(joints) - 1)


# 2. a workflow's own outputs are not a dataset's sources
def test_derived_motions_are_not_source_motions_unless_named(cat):
    run = cat.start_run("capture", "ds")
    source = cat.put_bytes("ds", "take.motion", b"source", kind="motion", member="take")
    digest, size = cat.objects.put_bytes(b"captured")
    cat.commit([ArtifactSpec("ds", "take.captured", "motion", digest, size, member="take",
                             producer="capture.captured:capture_model_motion", parents=[(source, "volumes")])],
               run_id=run)
    assert [i.name for i in dataset_items(cat, "ds", "dataset:motion")] == ["take.motion"]
    assert [i.name for i in dataset_items(cat, "ds", "dataset:motion?name=*.captured")] == ["take.captured"]
    only_derived = Catalog(cat.root.parent / "other")
    run = only_derived.start_run("capture", "studio")
    d, n = only_derived.objects.put_bytes(b"captured")
    only_derived.commit([ArtifactSpec("studio", "s.captured", "motion", d, n, member="s",
                                      producer="capture.captured:capture_model_motion")], run_id=run)
    with pytest.raises(WorkflowError, match=r"no ingested motion artifacts.*dataset:motion\?name="):
        dataset_items(only_derived, "studio", "dataset:motion")


# 3. names say what made them
def test_outputs_of_different_commands_do_not_share_a_name():
    from pdbv.workflows.cli.synthesize import _imitate_stage
    from pdbv.workflows.spec import load_workflow

    class Art:
        def __init__(self, name, member):
            self.name, self.member = name, member

    take, captured = Art("131_01.motion", "131_01"), Art("131_01.captured", "131_01")
    names = {_imitate_stage(take, "pinned", 0), _imitate_stage(captured, "pinned", 0),
             _imitate_stage(take, "free", 0), _imitate_stage(take, "free", 300)}
    assert len(names) == 4 and "imitate-pinned-of-captured" in names and "imitate-free-assist300N" in names
    feedback = load_workflow("feedback")
    assert "synthesis" not in feedback.stages and "fsynthesis" in feedback.stages


# 4. every BVH pdbv writes reads back at its own scale under --units auto
def _positions(motion: Motion) -> np.ndarray:
    return motion.joint_positions()


def _kinds_of_motion() -> dict:
    cmu31 = load_bvh(next(p for p in sample_paths() if p.stem == "131_01")).with_frames(slice(0, 20))
    iclone = load_bvh(next(p for p in sample_paths() if p.stem == "cmu_002_01")).with_frames(slice(0, 20))
    deepmimic = read_deepmimic(deepmimic_clips()["walk"]).with_frames(slice(0, 20))
    canonical = normalize(iclone, NormalizeParams(dofs="body", canonical=True))
    # A captured motion: joints named by the model, positions in metres, no source units.
    sk = Skeleton(("root", "b0_1", "b0_2"), np.array([-1, 0, 1]), np.array([[0, 0.9, 0], [0, 0.4, 0], [0, 0.4, 0]]),
                  (("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
                   ("Zrotation", "Xrotation", "Yrotation"), ("Zrotation", "Xrotation", "Yrotation")))
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (5, 3, 1))
    trans = np.tile(sk.offsets, (5, 1, 1))
    captured = Motion(sk, rot, trans, 10.0, {"source": "pdbv capture"})
    return {"cmu-31": cmu31, "iclone": iclone, "deepmimic": deepmimic, "canonical": canonical, "captured": captured}


@pytest.mark.parametrize("kind", ["cmu-31", "iclone", "deepmimic", "canonical", "captured"])
def test_every_kind_of_motion_pdbv_writes_re_reads_at_its_scale(kind):
    motion = _kinds_of_motion()[kind]
    back = bvh_to_motion(parse_bvh(format_bvh(motion_to_bvh(motion), precision=None)), units="auto")
    np.testing.assert_allclose(_positions(back), _positions(motion), atol=1e-6)


def test_a_captured_motion_exported_through_the_cli_re_ingests_at_its_scale(tmp_path):
    from conftest import run_pdbv

    from pdbv.ingest import motion_to_table

    root = tmp_path / "cat"
    cat = Catalog(root)
    motion = _kinds_of_motion()["captured"]
    cat.put_table("studio", "s.captured", motion_to_table(motion), kind="motion", member="s")
    cat.close()
    out = run_pdbv("export", "bvh", "studio/s.captured", "-o", tmp_path / "s.bvh", catalog=root)
    assert "units cm" in out
    run_pdbv("ingest", tmp_path / "s.bvh", "-d", "back", "--workers", "1", catalog=root)
    from pdbv.ingest import table_to_motion

    again = table_to_motion(Catalog(root).read_table("back/s.motion"))
    np.testing.assert_allclose(again.joint_positions(), motion.joint_positions(), atol=1e-5)


# 5. each file takes the manifest of its own folder
def test_files_of_two_folders_take_their_own_manifests(cat, dask_client, tmp_path):
    from pdbv.workflows.ingest import ingest_paths

    for folder, take, label in (("gestures", 0, "wave"), ("locomotion", 1, "walk")):
        (tmp_path / folder).mkdir()
        shutil.copy(sample_paths()[take], tmp_path / folder / f"{folder}.bvh")
        (tmp_path / folder / "MANIFEST.tsv").write_text(f"path\tlabel\n{folder}.bvh\t{label}\n")
    report = ingest_paths(cat, [tmp_path / "gestures", tmp_path / "locomotion"], "two", client=dask_client,
                          auto_manifests=True)
    assert sorted(p.parent.name for p in report.manifests) == ["gestures", "locomotion"]
    labels = {a.member: a.metadata.get("label") for a in cat.ls("two", kind="bvh")}
    assert labels == {"gestures": "wave", "locomotion": "walk"}


# 6. carving defaults to the visual hull (T = N)
def test_carving_defaults_to_every_camera():
    from pdbv.capture.carving import VoxelGrid, build_lookup_table, carve
    from pdbv.capture.synthetic import SyntheticRig, rig_cameras
    from pdbv.workflows.stages.capture import CarveParams

    cams = rig_cameras(SyntheticRig(n_cameras=2, width=40, height=30), np.zeros(3))
    table = build_lookup_table(VoxelGrid.from_bounds(np.array([[-0.5, 0, -0.5], [0.5, 1.8, 0.5]]), 12), cams)
    masks = [np.ones((30, 40), bool), np.zeros((30, 40), bool)]  # camera 1 sees nothing
    assert not carve(masks, table).any()                          # T = N = 2
    assert carve(masks, table, min_cameras=1).any()               # T = N - 1
    assert CarveParams().min_cameras == 0  # 0 = every camera, in the stage too


# 7. a subject whose path leaves the synthetic rig: the rig stands back, or is said to
def test_a_subject_leaving_the_rig_is_covered_by_standing_back_or_warned_about():
    import dataclasses

    from pdbv.capture.synthetic import SyntheticRig, render_session
    from pdbv.ingest import resample

    motion = load_bvh(next(p for p in sample_paths() if p.stem == "cmu_006_02"))
    motion = resample(motion, 5.0)  # 6 s of travel, 5.4 m of path
    rig = SyntheticRig(n_cameras=4, width=80, height=60, background_frames=1, cover_path=False)
    filmed = render_session(motion, rig)
    assert filmed.frames_outside and filmed.warnings and "--distance" in filmed.warnings[0]
    assert filmed.distance == rig.distance < filmed.covering_distance
    covered = render_session(motion, dataclasses.replace(rig, distance=filmed.covering_distance))
    assert covered.frames_outside == [] and covered.warnings == []
    # By default the rig stands back by itself: the whole walk in every view, no warning.
    auto = render_session(motion, dataclasses.replace(rig, cover_path=True))
    assert auto.frames_outside == [] and auto.warnings == [] and auto.distance == filmed.covering_distance
