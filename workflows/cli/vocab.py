"""`pdbv vocab`: querying derived vocabularies."""

from __future__ import annotations

import click

from .main import Context, main, pass_ctx
from .render import data_options, err, out, print_data, print_table
from .run import run_one_stage, stage_default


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
@data_options()
@pass_ctx
def vocab_ls(ctx: Context, dataset, fmt):
    """List vocabularies (latest versions)."""
    from ..vocab import list_vocabularies

    rows = list_vocabularies(ctx.open(), dataset)
    if fmt:
        return print_data(fmt, rows)
    print_table(None, ["dataset", "vocabulary", "version", "primitives", "segmentation", "embedding", "created"],
           [[r["dataset"], r["name"], r["version"], r["primitives"], r["segmentation"], r["embedding"],
             r["created"][:19]] for r in rows])


@vocab_group.command("show")
@click.argument("dataset")
@click.option("--name", default="vocabulary", show_default=True, help="The stage that built it.")
@data_options()
@pass_ctx
def vocab_show(ctx: Context, dataset, name, fmt):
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
                                                           "c_atn", "grouping", "max_diameter", "c_sap")
                            if v.metadata.get(k) is not None},
                report=v.report_location())
    if fmt:
        return print_data(fmt, info)
    out.print(f"[bold]{dataset}/{name}[/bold]: {info['primitives']} primitives from {info['exemplars']} exemplars")
    for lv, n in info["meta_levels"].items():
        out.print(f"  meta level {lv}: {n} behaviour(s)")
    out.print("  derived with " + ", ".join(f"{k}={val:.4g}" if isinstance(val, float) else f"{k}={val}"
                                          for k, val in info["provenance"].items()))
    out.print(f"  picture: {ctx.get_command(f'{dataset}/{name}.report')}", soft_wrap=True, highlight=False)


@vocab_group.command("primitives")
@click.argument("dataset")
@click.option("--name", default="vocabulary", show_default=True)
@click.option("--min-exemplars", type=int, default=0, help="Only primitives with at least this many exemplars.")
@data_options()
@pass_ctx
def vocab_primitives(ctx: Context, dataset, name, min_exemplars, fmt):
    """List a vocabulary's primitives."""
    from ..vocab import VocabularyRef

    rows = [r for r in VocabularyRef(ctx.open(), dataset, name).primitives().to_pylist() if r["exemplars"] >= min_exemplars]
    if fmt:
        return print_data(fmt, rows)
    levels = sorted(k for k in (rows[0] if rows else {}) if k.startswith("level"))
    print_table(None, ["primitive", "exemplars", "mean frames", "P(initial)", "support radius", *levels],
           [[r["primitive"], r["exemplars"], f"{r['mean_frames']:.1f}", f"{r['initial_probability']:.3f}",
             f"{r['support_radius']:.3g}", *[r[k] for k in levels]] for r in rows])


@vocab_group.command("transitions")
@click.argument("dataset")
@click.option("--name", default="vocabulary", show_default=True)
@click.option("--from", "from_primitive", type=int, help="Only transitions out of this primitive.")
@click.option("--level", type=int, default=1, show_default=True, help="1: between primitives; 2+: within meta behaviours.")
@data_options()
@pass_ctx
def vocab_transitions(ctx: Context, dataset, name, from_primitive, level, fmt):
    """Transition counts and probabilities between primitives (which primitives follow which)."""
    from ..vocab import VocabularyRef

    rows = [r for r in VocabularyRef(ctx.open(), dataset, name).transitions().to_pylist()
            if r["level"] == level and (from_primitive is None or r["from_primitive"] == from_primitive)]
    if fmt:
        return print_data(fmt, rows)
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


@main.command("report")
@click.argument("dataset")
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False), metavar="DIR",
              help="Folder for index.html and its pictures (made if missing).")
@click.option("--name", default="vocabulary", show_default=True, help="The vocabulary's stage name.")
@click.option("--exemplars", type=click.IntRange(1), default=4, show_default=True,
              help="Exemplars each primitive's skeleton plays.")
@click.option("--samples", type=click.IntRange(0), default=2, show_default=True,
              help="Sampled trajectories each primitive's skeleton plays after them.")
@pass_ctx
def report(ctx: Context, dataset, output, name, exemplars, samples):
    """Write a dataset's vocabulary as a static HTML page (no server; open DIR/index.html
    in any browser): each primitive with its exemplar count and its exemplars and samples
    played as skeletons, the vocabulary's picture, the transitions as a matrix, the meta
    levels, and the evaluation where `pdbv evaluate` (or the pdbv workflow) ran one.

    \b
    Example:
      pdbv report cmu-131 -o cmu-131-report/     # then open cmu-131-report/index.html
    """
    from pathlib import Path

    from ..report_page import write_vocabulary_report

    page = write_vocabulary_report(ctx.open(), dataset, output, name, exemplars, samples)
    size = sum(p.stat().st_size for p in Path(output).iterdir() if p.is_file())
    out.print(f"wrote {page} ({size / 2**20:.1f} MiB with its pictures); open it in a browser: "
              f"{page.resolve().as_uri()}", highlight=False)


_EVALUATE = "evaluate_vocabulary"


@main.command("evaluate")
@click.argument("dataset")
@click.option("--label-column", default=stage_default(_EVALUATE, "label_column"), show_default=True,
              help="The manifest column with the activity label.")
@click.option("--group-column", default=stage_default(_EVALUATE, "group_column"), show_default=True,
              help="Classification leaves out one value of this column at a time (unseen styles).")
@click.option("--decoding", default=stage_default(_EVALUATE, "decoding"), show_default=True, metavar="HOW",
              help="What held-out segments are compared with the training segments by: 'ensemble' (each "
                   "kind of feature alone, their votes weighted by how well each classified the training "
                   "styles, each held out in turn), 'select' (whichever of the vocabulary's features, the other "
                   "kind, both, or a kind's motion shape classified them best), or one of them: positions, "
                   "angles, positions+angles (angles+positions for a vocabulary of joint angles), "
                   "angles-shape (with --shape-views angles).")
@click.option("--votes", type=click.Choice(["select", "primitives", "exemplars"]),
              default=stage_default(_EVALUATE, "votes"), show_default=True,
              help="What the training segments a held-out segment decodes to vote with: their own labels "
                   "(exemplars), their primitives' label distributions, or 'select' (chosen with --decoding "
                   "on the training styles).")
@click.option("--balance-posture", default=stage_default(_EVALUATE, "balance_posture"), show_default=True,
              metavar="KINDS", help="Kinds of feature (comma-separated; '' for none) compared as motion plus mean "
                                    "pose, each weighed by its spread, so that a style's stoop counts no more than "
                                    "its movement.")
@click.option("--shape-views", default=stage_default(_EVALUATE, "shape_views"), show_default=True,
              metavar="KINDS", help="Kinds of feature (comma-separated; '' for none) also compared by the shape of "
                                    "their motion alone (each segment about its mean pose, divided by its RMS), so "
                                    "that a style's larger or smaller movement counts for nothing; in the ensemble "
                                    "the kind's two views vote as one.")
@data_options(json_help="Print the summary as JSON.")
@click.option("--scheduler", metavar="ADDRESS")
@click.option("--workers", type=click.IntRange(1))
@pass_ctx
def evaluate_cmd(ctx: Context, dataset, label_column, group_column, decoding, votes, balance_posture, shape_views,
                 fmt, scheduler, workers):
    """Score DATASET's vocabulary against its takes' labels (ingested with a MANIFEST.tsv).

    Primitives and meta levels: purity, adjusted Rand index and chance purity against the
    labels, the share of same-primitive pairs that cross takes and styles and how often
    those agree on the label, beside PCA and spatial Isomap grouped the same way to the same count.
    Classification: each value of --group-column held out in turn, the vocabulary derived
    again from the rest, its takes classified by the training segments their segments decode
    to (voting with their primitives or their own labels, in each kind of feature, each
    kind's votes, joint angles' pooled with those of their motion's shape, weighed by how
    well it read the training styles), beside the majority label and 1-NN on PCA of whole takes. Stored (versioned, with
    lineage) as the tables `evaluation` and `evaluation_folds` and a picture; the `pdbv`
    workflow runs the same stage.

    \b
    Examples:
      pdbv run pdbv -d gestures && pdbv evaluate gestures
      pdbv evaluate gestures --decoding angles      # one way of comparing, not weighed
      pdbv evaluate gestures --decoding select      # one way per fold, chosen by the training styles
      pdbv evaluate gestures --votes primitives     # the primitives vote, not the exemplars
      pdbv evaluate gestures --balance-posture ''   # joint angles compared sample by sample
      pdbv evaluate gestures --shape-views ''       # no kind compared by its motion's shape alone
      pdbv catalog query "SELECT method, value FROM evaluation WHERE scope = 'classification'"
    """
    from pdbv.derive.evaluation import describe_choices, way_text

    produced = run_one_stage(ctx, "evaluate", dataset, "evaluation", title="evaluate",
                             params={"label_column": label_column, "group_column": group_column,
                                     "decoding": decoding, "votes": votes, "balance_posture": balance_posture,
                                     "shape_views": shape_views},
                             scheduler=scheduler, workers=workers, show=not fmt)
    summary = produced["scores"].metadata["summary"]
    if fmt:
        return print_data(fmt, summary)
    out.print(f"{summary['takes']} takes, {summary['segments']} segments ({summary['segments_per_take']:.1f} per "
              "take)", highlight=False)
    if "warning" in summary:
        err.print(f"[yellow]{summary['warning']}[/yellow]", highlight=False)
        return None
    p = summary["primitives"]
    b = p["baselines"]
    print_table(f"primitives against {label_column}", ["groups", "count", "purity", "ARI", "chance purity",
                                                       "cross-style pairs", "cross-style precision"],
                [["vocabulary", p["count"], _f(p["purity"]), _f(p["ari"]), _f(p["chance_purity"]),
                  _f(p["cross_style_share"]), _f(p["cross_style_precision"])],
                 *[[f"{name} (same count)", v["count_matched"], _f(v["purity_matched"]), _f(v["ari_matched"]), "", "",
                    ""] for name, v in b.items()],
                 *[[f"meta level {m['level']}", m["count"], _f(m["purity"]), _f(m["ari"]), _f(m["chance_purity"]),
                    _f(m["cross_style_share"]), _f(m["cross_style_precision"])] for m in summary["meta"]["levels"]]])
    c = summary.get("classification")
    if c:
        others = "".join(f", 1-NN on PCA of {k[len('nn_pca_'):]} {_f(v)}" for k, v in sorted(c.items())
                         if k.startswith("nn_pca_"))
        decoded = describe_choices(c)
        fixed = ", ".join(f"{way_text(k[len('vocabulary_'):])} {_f(v)}" for k, v in sorted(c.items())
                          if k.startswith("vocabulary_"))
        how = f" (segments compared by {decoded}{'; each alone: ' + fixed if fixed else ''})" if decoded else ""
        out.print(f"classification of takes in unseen {group_column} values: vocabulary {_f(c['vocabulary'])}{how}, "
                  f"1-NN on PCA {_f(c['nn_pca'])}{others}, majority {_f(c['majority'])}", highlight=False)
    out.print(f"picture: {ctx.get_command(produced['report'].ref)}", soft_wrap=True, highlight=False)
    return None


def _f(value) -> str:
    return "n/a" if value is None else f"{value:.3f}"
