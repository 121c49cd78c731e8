"""`pdbv vocab`: querying derived vocabularies."""

from __future__ import annotations

import click

from .main import Context, main, pass_ctx
from .render import (
    out,
    print_json,
    print_table,
)


@main.group("vocab")
def vocab_group():
    """Query derived behaviour vocabularies: primitives, transitions, meta levels, exports.

    \b
    SQL across all vocabularies works too (views primitives, exemplars, transitions,
    meta_levels, flowfields), for example:
      pdbv catalog query "SELECT _dataset, primitive, exemplars FROM primitives WHERE exemplars >= 10 AND c_ctn = 10"
      pdbv catalog query "SELECT to_primitive, probability FROM transitions WHERE level = 1 AND from_primitive = 5"
      pdbv catalog query "SELECT segmentation, count(*) FROM primitives GROUP BY 1"
    """


@vocab_group.command("ls")
@click.option("--dataset", "-d", help="Only this dataset.")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def vocab_ls(ctx: Context, dataset, as_json):
    """List vocabularies (latest versions)."""
    from ..vocab import list_vocabularies

    rows = list_vocabularies(ctx.open(), dataset)
    if as_json:
        return print_json(rows)
    print_table(None, ["dataset", "vocabulary", "version", "primitives", "segmentation", "embedding", "created"],
           [[r["dataset"], r["name"], r["version"], r["primitives"], r["segmentation"], r["embedding"],
             r["created"][:19]] for r in rows])


@vocab_group.command("show")
@click.argument("dataset")
@click.option("--name", default="vocabulary", show_default=True, help="The stage that built it.")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def vocab_show(ctx: Context, dataset, name, as_json):
    """Summarize a dataset's vocabulary: primitives, meta levels, provenance, picture."""
    from ..vocab import VocabularyRef

    v = VocabularyRef(ctx.open(), dataset, name)
    prims = v.primitives().to_pylist()
    meta = v.table("meta_levels").to_pylist()
    levels = sorted({m["level"] for m in meta})
    info = dict(dataset=dataset, vocabulary=name, primitives=len(prims),
                exemplars=sum(p["exemplars"] for p in prims),
                meta_levels={lv: len({m["behavior"] for m in meta if m["level"] == lv}) for lv in levels},
                provenance={k: v.metadata.get(k) for k in ("segmentation", "embedding_method", "n_neighbors", "c_ctn",
                                                           "c_atn", "c_sap")},
                report=v.report_location())
    if as_json:
        return print_json(info)
    out.print(f"[bold]{dataset}/{name}[/bold]: {info['primitives']} primitives from {info['exemplars']} exemplars")
    for lv, n in info["meta_levels"].items():
        out.print(f"  meta level {lv}: {n} behaviour(s)")
    out.print("  derived with " + ", ".join(f"{k}={val}" for k, val in info["provenance"].items()))
    out.print(f"  picture: {info['report']}", soft_wrap=True)


@vocab_group.command("primitives")
@click.argument("dataset")
@click.option("--name", default="vocabulary", show_default=True)
@click.option("--min-exemplars", type=int, default=0, help="Only primitives with at least this many exemplars.")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def vocab_primitives(ctx: Context, dataset, name, min_exemplars, as_json):
    """List a vocabulary's primitives."""
    from ..vocab import VocabularyRef

    rows = [r for r in VocabularyRef(ctx.open(), dataset, name).primitives().to_pylist() if r["exemplars"] >= min_exemplars]
    if as_json:
        return print_json(rows)
    levels = sorted(k for k in (rows[0] if rows else {}) if k.startswith("level"))
    print_table(None, ["primitive", "exemplars", "mean frames", "P(initial)", "support radius", *levels],
           [[r["primitive"], r["exemplars"], f"{r['mean_frames']:.1f}", f"{r['initial_probability']:.3f}",
             f"{r['support_radius']:.3g}", *[r[k] for k in levels]] for r in rows])


@vocab_group.command("transitions")
@click.argument("dataset")
@click.option("--name", default="vocabulary", show_default=True)
@click.option("--from", "from_primitive", type=int, help="Only transitions out of this primitive.")
@click.option("--level", type=int, default=1, show_default=True, help="1: between primitives; 2+: within meta behaviours.")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def vocab_transitions(ctx: Context, dataset, name, from_primitive, level, as_json):
    """Transition counts and probabilities between primitives (which primitives follow which)."""
    from ..vocab import VocabularyRef

    rows = [r for r in VocabularyRef(ctx.open(), dataset, name).transitions().to_pylist()
            if r["level"] == level and (from_primitive is None or r["from_primitive"] == from_primitive)]
    if as_json:
        return print_json(rows)
    print_table(None, ["level", "behaviour", "from", "to", "count", "probability"],
           [[r["level"], r["behavior"], r["from_primitive"], r["to_primitive"], r["count"], f"{r['probability']:.3f}"]
            for r in rows])


@vocab_group.command("export")
@click.argument("dataset")
@click.argument("primitive", type=int)
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False), help="Folder for the BVH files.")
@click.option("--name", default="vocabulary", show_default=True)
@click.option("--samples", type=click.IntRange(0), default=5, show_default=True, help="Sampled trajectories to write.")
@pass_ctx
def vocab_export(ctx: Context, dataset, primitive, output, name, samples):
    """Write a primitive's exemplars and sampled trajectories as BVH on the source skeleton."""
    from ..vocab import VocabularyRef

    paths = VocabularyRef(ctx.open(), dataset, name).export_bvh(primitive, output, samples)
    out.print(f"wrote {len(paths)} BVH file(s) to {output}")
    for p in paths:
        out.print(f"  {p.name}")
