"""`pdbv synthesize`, `pdbv classify` and `pdbv imitate`: putting a vocabulary and a humanoid to work."""

from __future__ import annotations

import sys

import click

from pdbv.catalog import parse_ref, sanitize_name

from ..runner import artifact_name_parts
from .main import EXIT_SHORT, Context, main, pass_ctx
from .render import err, out
from .run import run_one_stage, stage_default


def _vocab_inputs(name: str, tables=("primitives", "transitions", "flowfields")) -> dict:
    """Inputs reading the vocabulary built by stage ``name`` (a dataset may hold several)."""
    return {t: f"dataset:vocabulary?name={name}.{t}" for t in tables}


_SYNTH = "synthesize_motion"


@main.command("synthesize")
@click.argument("dataset")
@click.option("--frames", type=click.IntRange(1), default=stage_default(_SYNTH, "frames"), show_default=True)
@click.option("--method", type=click.Choice(["forward", "concatenation"]), default=stage_default(_SYNTH, "method"),
              show_default=True,
              help="forward: flowfields with a random-walk arbitrator; concatenation: eagerly evaluated trajectories.")
@click.option("--seed", type=int, default=stage_default(_SYNTH, "seed"), show_default=True)
@click.option("--validity", type=float, default=stage_default(_SYNTH, "validity"), show_default=True,
              help="Concatenation: transition-validity distance (rad).")
@click.option("--max-jump", type=float, default=stage_default(_SYNTH, "max_jump"), show_default=True,
              help="Forward: largest jump to a successor's start (rad); 0: a dead end instead (the seed's rule).")
@click.option("--restart", is_flag=True, help="Forward: at a dead end begin a new performance instead of stopping.")
@click.option("--vocabulary", "vocab_name", default="vocabulary", show_default=True, help="The stage that built the vocabulary.")
@click.option("--name", "out_name", default=None,
              help="Name of the result (a workflow stage name). Default: what made it, "
                   "synthesis-METHOD-FRAMESf-seedSEED[-restart], so results of other settings (and the "
                   "feedback workflow's) never share a name.")
@click.option("--scheduler", metavar="ADDRESS")
@click.option("--workers", type=click.IntRange(1))
@pass_ctx
def synthesize_cmd(ctx: Context, dataset, frames, method, seed, validity, max_jump, restart, vocab_name, out_name,
                   scheduler, workers):
    """Synthesize a motion from DATASET's vocabulary (versioned, with lineage to the vocabulary).

    Exit status 0 when all --frames were made; 3 when a dead end stopped synthesis short
    (the shorter result is still stored, and printed with its exact reference); 1 on errors.

    \b
    Examples:
      pdbv synthesize cmu-131 --frames 2000
      pdbv synthesize cmu-131 --method concatenation --seed 3
      pdbv export bvh cmu-131/synthesis-forward-2000f-seed0.motion -o synth.bvh
    """
    out_name = out_name or f"synthesis-{method}-{frames}f-seed{seed}" + ("-restart" if restart else "")
    produced = run_one_stage(ctx, "synthesize", dataset, "synthesis", name=out_name, inputs=_vocab_inputs(vocab_name),
                             params={"method": method, "frames": frames, "seed": seed, "validity": validity,
                                     "max_jump": max_jump, "restart": restart},
                             title="synthesize", scheduler=scheduler, workers=workers)
    art = produced["motion"]
    m = art.metadata
    out.print(f"{art.ref}: {m['frames']} of {m['requested_frames']} frames ({m['frames'] / m['frame_rate']:.1f} s at "
              f"{m['frame_rate']:g} fps), {m['switches']} primitive(s) in sequence, jerk p95 {m['jerk']['p95']:.3g} rad/s^3 "
              "(of the joint-angle vector)", highlight=False)
    if m.get("restarts"):
        out.print(f"{m['restarts']} dead end(s), each followed by a new performance; first: "
                  f"{m['first_dead_ends'][0]['reason']}", highlight=False)
    if m.get("dead_end"):
        d = m["dead_end"]
        out.print(f"[yellow]dead end[/yellow] at frame {d['frame']} (primitive {d['primitive']}): {d['reason']}",
                  highlight=False)
    out.print(f"picture: {ctx.get_command(produced['report'].ref)}", soft_wrap=True, highlight=False)
    if m["frames"] < m["requested_frames"]:
        err.print(f"[yellow]pdbv: stopped short:[/yellow] {m['frames']} of the {m['requested_frames']} frames asked for "
                  "(use --restart to begin a new performance at a dead end)", highlight=False)
        sys.exit(EXIT_SHORT)


@main.command("classify")
@click.argument("dataset")
@click.argument("motion")
@click.option("--interval", type=click.IntRange(1), default=stage_default("classify_motion", "interval"),
              show_default=True, help="Decision interval, frames.")
@click.option("--horizon", type=click.IntRange(1), default=stage_default("classify_motion", "horizon"),
              show_default=True, help="Prediction horizon, frames.")
@click.option("--space", type=click.Choice(["hands", "joints"]), default=stage_default("classify_motion", "space"),
              show_default=True,
              help="Match predicted and observed hand positions (the seed's), or joint angles.")
@click.option("--vocabulary", "vocab_name", default="vocabulary", show_default=True)
@click.option("--scheduler", metavar="ADDRESS")
@click.option("--workers", type=click.IntRange(1))
@pass_ctx
def classify_cmd(ctx: Context, dataset, motion, interval, horizon, space, vocab_name, scheduler, workers):
    """Classify and encode MOTION (an artifact name in DATASET, e.g. 131_02.motion) with the vocabulary.

    Prints the controller string (the winning primitives with repeats merged) and the
    end-effector error of the encoded trajectory; the encoding, the encoded motion and a
    picture are stored with lineage.

    \b
    Example:
      pdbv classify cmu-131 131_02.motion --interval 10 --horizon 10
    """
    from pdbv.catalog import validate_name

    validate_name(motion, "artifact")
    art = ctx.open().get(f"{dataset}/{motion}")
    member, stage, _ = artifact_name_parts(art.name, art.member)
    stage_name = sanitize_name(f"classify-{member or stage}".replace(".", "-"))
    produced = run_one_stage(ctx, "classify", dataset, "classify", name=stage_name,
                             inputs={**_vocab_inputs(vocab_name, ("primitives", "flowfields", "exemplars")),
                                     "motion": f"dataset:motion?name={motion}"},
                             params={"interval": interval, "horizon": horizon, "space": space},
                             title="classify", scheduler=scheduler, workers=workers)
    art = produced["encoding"]
    m = art.metadata
    error = m["end_effector_error_cm"]
    predicted = m["intervals"] - m["unknown_intervals"]
    out.print(f"controller: {m['controller'] if m['controller'] else 'n/a (no interval was predicted)'}",
              highlight=False)
    out.print(f"predicted {predicted} of {m['intervals']} interval(s); end-effector error over them "
              + (f"{error:.1f} cm" if error is not None else "n/a"), highlight=False)
    for w in m.get("winners", [])[:8]:
        labels = ", ".join(f"{k} {v}" for k, v in w["labels"].items()) or "no labelled exemplars"
        behaviour = f", level-{w['behaviour_level']} behaviour {w['behaviour']}" if w.get("behaviour") is not None else ""
        out.print(f"  primitive {w['primitive']}: won {w['intervals']} interval(s){behaviour}; exemplars: {labels}",
                  highlight=False)
    if m.get("label"):
        votes = ", ".join(f"{k} {v:g}" for k, v in m["label_votes"].items())
        out.print(f"activity: {m['label']} (votes by intervals won: {votes})", highlight=False)
    elif predicted:
        out.print("activity: n/a (the vocabulary's takes carry no labels: ingest them with a MANIFEST.tsv)",
                  highlight=False)
    out.print(f"picture: {ctx.get_command(produced['report'].ref)}", soft_wrap=True, highlight=False)


@main.command("imitate")
@click.argument("ref")
@click.option("--mode", type=click.Choice(["replay", "pinned", "free"]), default=stage_default("imitate_motion", "mode"),
              show_default=True,
              help="replay: kinematics; pinned: torso pinned, stable PD; free: floating base.")
@click.option("--assist", type=float, default=stage_default("imitate_motion", "root_assist"), show_default=True,
              help="Free mode: root-assist force cap (N).")
@click.option("--filmstrip", type=click.IntRange(0), default=stage_default("imitate_motion", "filmstrip_frames"),
              show_default=True, help="Frames in the filmstrip PNG.")
@click.option("--scheduler", metavar="ADDRESS")
@click.option("--workers", type=click.IntRange(1))
@pass_ctx
def imitate_cmd(ctx: Context, ref, mode, assist, filmstrip, scheduler, workers):
    """Track motion REF (dataset/name) with the pybullet DeepMimic humanoid, headless.

    Stores the rollout (per-frame link poses and joint errors, Parquet), the performed
    motion (BVH-exportable), an MCAP of foxglove.FrameTransform messages per link (opens in
    Foxglove) and a filmstrip PNG, with lineage to REF. DeepMimic clips are tracked as they
    are; CMU, Bandai Namco and IClone motions are retargeted to the humanoid first (the
    retargeting's joint-position error, foot heights and sliding are in the metadata).

    \b
    Examples:
      pdbv imitate clips/humanoid3d_walk.motion --mode pinned
      pdbv imitate cmu-131/131_01.motion --mode free --assist 300
    """
    dataset, name, _ = parse_ref(ref)
    art = ctx.open().get(ref)
    stage_name = _imitate_stage(art, mode, assist)
    produced = run_one_stage(ctx, "imitate", dataset, "imitate", name=stage_name,
                             inputs={"motion": f"dataset:{art.kind}?name={art.name}"},
                             params={"mode": mode, "root_assist": assist, "filmstrip_frames": filmstrip},
                             title="imitate", scheduler=scheduler, workers=workers)
    out_art = produced["rollout"]
    m = out_art.metadata
    out.print(f"{mode}: mean joint error {m['mean_joint_error_rad']:.3f} rad (max {m['max_joint_error_rad']:.2f}), "
              f"end effectors {m['mean_end_effector_error_m'] * 100:.1f} cm, root {m['root_error_m'] * 100:.1f} cm, "
              f"{m['real_time_factor']:.0f}x real time"
              + (f", fell at {m['time_to_fall_s']:.2f} s" if m.get("time_to_fall_s") is not None else "")
              + (f", assist up to {m['max_assist_force_n']:.0f} N" if m.get("max_assist_force_n") else ""),
              highlight=False)
    if "retarget_leg_joint_error_mean_m" in m:
        out.print(f"retargeted: leg joints {m['retarget_leg_joint_error_mean_m'] * 100:.1f} cm from the scaled source, "
                  f"arms {m['retarget_arm_joint_error_mean_m'] * 100:.1f} cm; ankle heights p5/p50/p95 "
                  f"{m['retarget_foot_height_p5_m']:.3f}/{m['retarget_foot_height_p50_m']:.3f}/"
                  f"{m['retarget_foot_height_p95_m']:.3f} m; foot sliding {m['retarget_foot_sliding_m_per_s']:.3f} m/s",
                  highlight=False)
    for kind in ("mcap", "filmstrip", "tracked"):
        a = produced[kind]
        out.print(f"  {kind}: {ctx.get_command(a.ref)}", soft_wrap=True, highlight=False)


def _imitate_stage(art, mode: str, assist: float) -> str:
    """The stage (so the artifact) name of an imitation: what made it. Imitating a take and
    its captured motion, or free mode with and without assist, never share a name."""
    name = f"imitate-{mode}"
    if mode == "free" and assist:
        name += f"-assist{assist:g}N"
    member, stage, output = artifact_name_parts(art.name, art.member)
    what = ".".join(p for p in (stage, output) if p) if member else (output or "")
    if what not in ("motion", ""):  # a derived motion of the member: member.captured, member.tracked
        name += "-of-" + what
    return sanitize_name(name.replace(".", "-"))
