"""Vocabulary quality on labelled takes: the product's own evaluation, beside baselines.

Runs what a user runs on any folder of BVH files with a MANIFEST.tsv (columns ``file`` or
``path``, the label column and the group column at least): the takes are ingested into a
fresh catalog, the bundled ``pdbv`` workflow derives the vocabulary (at our defaults, then
with the seed's sweep-and-prune grouping in place of complete linkage, then at the seed's
exact configuration, ``--preset seed``) and its ``evaluation`` stage scores
it without being told the labels in advance: primitives and meta levels against the labels,
baselines at matched group counts, and leave-one-group-out classification of whole takes.

Beside it, in the same run: the peer, scikit-learn's 1-nearest-neighbour classifier on
scikit-learn PCA of the same time-normalised takes under the same folds (the ratio
vocabulary / peer is printed), and sequentially continuous ST-Isomap of every frame against
PCA of the same temporal windows (cross-take kNN label agreement), at our defaults and
with the seed's graph (``seed_knn_agreement``). And a bound: scipy's
Ward linkage on PCA of the same segments, told the group count and cut at counts from the
number of labels to half the segments, gives the purity and ARI a grouping of these
segments reaches at each count (``grouping_bound``: the best ARI, and the best ARI at
purity >= 0.90), beside the primitives and meta levels at their own counts. And what the
segments allow of two goals (``goal_bounds``): how often a segment's nearest segments of
another group carry its label (the most a cross-group precision can be, at a share that
reaches beyond them), and the purity left above the best baseline at the primitives' count;
the continuous scores add the raw windows' own agreement (what PCA of them keeps). And how
far the top meta level's ARI moves with Louvain's node order alone (``meta_order_spread``:
ours over seeded node orders, and networkx's ``louvain_communities``, the peer, over seeds).

    python benchmarks/vocabulary_quality.py --data ../shared/data --only bow bye byebye guide
    python benchmarks/vocabulary_quality.py --data DIR --label-column label --group-column style --json q.json
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import add_data_and_json_arguments, print_table, write_json  # noqa: E402
from _data import SHARED  # noqa: E402

from pdbv.catalog import Catalog  # noqa: E402
from pdbv.derive.evaluation import knn_label_agreement, leave_one_group_out  # noqa: E402
from pdbv.derive.isomap import ContinuousSTIsomap, temporal_windows  # noqa: E402
from pdbv.derive.segmentation import Interval  # noqa: E402
from pdbv.derive.timenorm import time_normalize  # noqa: E402
from pdbv.ingest import feature_view, preset_joints, read_manifest, table_to_motion  # noqa: E402
from pdbv.workflows.ingest import ingest_paths  # noqa: E402
from pdbv.workflows.runner import connect, disconnect, run_workflow  # noqa: E402
from pdbv.workflows.spec import load_workflow, presets  # noqa: E402

DATASET = "quality"
# Configurations beside the bundled presets: the default with one choice changed.
CONFIG_SETS = {"sweep-and-prune": ["groups.method=sweep-and-prune"]}


def labelled_files(data: Path, label_column: str, group_column: str, only: list[str] | None):
    """(BVH path, labels) of every file the folder's MANIFEST.tsv labels in both columns."""
    manifest = data / "MANIFEST.tsv"
    if not manifest.exists():
        raise SystemExit(f"{data}: no MANIFEST.tsv (columns file/path, {label_column}, {group_column})")
    labels = read_manifest(manifest)
    out = []
    for path in sorted(data.rglob("*.bvh")):
        row = labels.get(str(path.resolve())) or labels.get(str(path)) or labels.get(path.name) or {}
        label, group = row.get(label_column), row.get(group_column)
        if label in (None, "") or group in (None, ""):
            continue
        if only and str(label) not in only:
            continue
        out.append((path, row))
    if not out:
        raise SystemExit(f"{data}: no BVH file has both {label_column!r} and {group_column!r} in MANIFEST.tsv")
    return manifest, out


def peer_classification(rows: np.ndarray, labels: np.ndarray, groups: np.ndarray, n_components: int) -> float:
    """scikit-learn's 1-NN on scikit-learn's PCA, leave one group out (weighted by takes)."""
    from sklearn.decomposition import PCA
    from sklearn.neighbors import KNeighborsClassifier

    correct = 0
    for _, train, test in leave_one_group_out(groups):
        pca = PCA(n_components=min(n_components, int(train.sum()) - 1), svd_solver="full").fit(rows[train])
        knn = KNeighborsClassifier(n_neighbors=1).fit(pca.transform(rows[train]), labels[train])
        correct += int((knn.predict(pca.transform(rows[test])) == labels[test]).sum())
    return correct / len(labels)


def continuous_scores(cat: Catalog, label_column: str, k: int) -> dict:
    """Sequentially continuous ST-Isomap of every frame (the derive-continuous stage's
    defaults: upper-body DOF) and PCA of the same temporal windows: cross-take kNN agreement."""
    from pdbv.derive.isomap import PCAEmbedding

    defaults = ContinuousSTIsomap()
    parts, clips, labels = [], [], []
    for k_take, art in enumerate(sorted(cat.ls(DATASET, kind="motion"), key=lambda a: a.name)):
        motion = table_to_motion(cat.read_table(art))
        view = feature_view(motion, joints=preset_joints(motion.skeleton, "upper-body", motion.metadata),
                            include_root=False)
        parts.append(view.values)
        clips += [k_take] * len(view.values)
        labels += [str(art.metadata.get(label_column))] * len(view.values)
    X, clips, labels = np.vstack(parts), np.array(clips), np.array(labels)
    t0 = time.perf_counter()
    Y = ContinuousSTIsomap().fit(X, clips).embedding_
    seconds = time.perf_counter() - t0
    seed = ContinuousSTIsomap(**presets()["seed"]["embed_frames"]).fit(X, clips).embedding_
    windows = temporal_windows(X, clips, defaults.window)
    P = PCAEmbedding(defaults.n_components).fit(windows).embedding_
    return {"frames": int(len(X)), "knn_agreement": knn_label_agreement(Y, labels, clips, k),
            "seed_knn_agreement": knn_label_agreement(seed, labels, clips, k),
            "pca_knn_agreement": knn_label_agreement(P, labels, clips, k),
            "raw_windows_knn_agreement": knn_label_agreement(windows, labels, clips, k), "seconds": seconds}


def vocabulary_segments(cat: Catalog, run, label_column: str, group_column: str
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The time-normalised segments a run's vocabulary was derived from, in the features it
    compared them by, and each segment's take label and group (style)."""
    from pdbv.derive.timenorm import segment_matrix

    emb = next(s for s in run.slots if s.stage == "embedding").outputs["embedding"].artifact.metadata
    emb = emb.get("parameters", {})
    motions, labels, groups = {}, {}, {}
    for art in cat.ls(DATASET, kind="motion"):
        name = art.name.removesuffix(".motion")
        motions[name] = table_to_motion(cat.read_table(art))
        labels[name] = str(art.metadata.get(label_column))
        groups[name] = str(art.metadata.get(group_column))
    segments = {}
    for slot in run.slots:
        if slot.stage == "segments":
            art = slot.outputs["segments"].artifact
            segments[art.name.removesuffix(".segments")] = cat.read_table(art)
    X, clips, *_ = segment_matrix(motions, segments, emb.get("dofs", "body"), bool(emb.get("include_root")),
                                  int(emb.get("length", 100)), emb.get("features", "angles"))
    return X, np.array([labels[c] for c in clips]), np.array([groups[c] for c in clips])


def meta_order_spread(cat: Catalog, run, label_column: str, orders: int = 20) -> dict | None:
    """How far the top meta level's ARI moves with Louvain's node order alone, on the run's own
    graph of primitives (its groups and stored neighbours, at the run's meta parameters).

    Ours (``derive.grouping.louvain``, which visits nodes in index order) on ``orders`` seeded
    permutations of the nodes, the one of them with the highest modularity, and the peer,
    networkx's ``louvain_communities`` with ``orders`` seeds: if the goal lies inside this
    spread, no choice of optimiser order meets it for a reason."""
    import networkx as nx

    from pdbv.derive.grouping import TransitionCommunities, adjusted_rand_index, louvain, modularity
    from pdbv.workflows.codecs import codec

    slot = {s.stage: s for s in run.slots}
    groups = slot["groups"].outputs["groups"].artifact
    distances = slot["embedding"].outputs["distances"].artifact
    params = groups.parameters  # the stage's every parameter, as it ran
    if params["meta_method"] != "communities" or not params["meta_levels"]:
        return None
    table = cat.read_table(groups)
    prim = table.column("level1").to_numpy()
    clips = np.array(table.column("clip").to_pylist())
    neighbors = np.asarray(codec(distances.kind).decode(cat.get_bytes(distances))["neighbors"])
    label_of = {a.name.removesuffix(".motion"): str(a.metadata.get(label_column)) for a in cat.ls(DATASET, kind="motion")}
    truth = np.array([label_of[c] for c in clips])
    levels, resolution = int(params["meta_levels"]), float(params["meta_resolution"])
    W = TransitionCommunities(n_levels=levels, n_neighbors=int(params["meta_neighbors"]),
                              resolution=resolution).fit(prim, clips, neighbors).graph_

    def score(community: np.ndarray) -> tuple[float, int, float]:
        return (modularity(W, community, resolution), len(np.unique(community)),
                adjusted_rand_index(community[prim], truth))

    rng = np.random.default_rng(0)
    ours = []
    for _ in range(orders):
        perm = rng.permutation(W.shape[0])
        passes = louvain(W[perm][:, perm], resolution, levels)
        community = np.arange(W.shape[0])
        if passes:
            community[perm] = passes[-1]
        ours.append(score(community))
    graph = nx.from_scipy_sparse_array(W)
    peer = []
    for seed in range(orders):
        community = np.empty(W.shape[0], dtype=np.int64)
        for k, members in enumerate(nx.community.louvain_communities(graph, weight="weight", resolution=resolution,
                                                                      seed=seed)):
            community[list(members)] = k
        peer.append(score(community))

    def spread(rows):
        ari = [r[2] for r in rows]
        return {"ari_min": min(ari), "ari_max": max(ari), "ari_mean": float(np.mean(ari)),
                "groups_min": min(r[1] for r in rows), "groups_max": max(r[1] for r in rows),
                "best_modularity_ari": max(rows)[2]}

    return {"orders": orders, "ours": spread(ours), "networkx": spread(peer)}


def grouping_bound(X: np.ndarray, labels: np.ndarray, counts: list[int], n_components: int = 15) -> dict:
    """How purity and ARI trade against each other for a grouping of these segments that
    is told the group count: scipy's Ward linkage on scikit-learn PCA of the segments, cut
    at every count in ``counts``. The vocabulary's primitives and meta levels sit on the
    same segments, so no goal this curve cannot reach at once is a goal of the grouping."""
    from scipy.cluster.hierarchy import fcluster, ward
    from sklearn.decomposition import PCA

    from pdbv.derive.grouping import adjusted_rand_index, weighted_purity

    Z = PCA(n_components=min(n_components, len(X) - 1), random_state=0).fit_transform(X)
    tree = ward(Z)
    curve = []
    for k in sorted(set(counts)):
        groups = fcluster(tree, k, criterion="maxclust")
        curve.append({"groups": int(groups.max()), "purity": weighted_purity(groups, labels),
                      "ari": adjusted_rand_index(groups, labels)})
    pure = [c for c in curve if c["purity"] >= 0.90]
    return {"method": f"scipy Ward linkage on PCA({n_components}) of the segments, cut at each count",
            "curve": curve, "best_ari": max(curve, key=lambda c: c["ari"]),
            "best_ari_at_purity_0.90": max(pure, key=lambda c: c["ari"]) if pure else None}


def goal_bounds(X: np.ndarray, labels: np.ndarray, groups: np.ndarray, summary: dict) -> dict:
    """What the segments themselves allow of two of issue #17's goals, read with the labels.

    ``cross_group_nearest_agreement``: for k = 1, 3, 10, how often a segment's k nearest
    segments of other groups (styles), in the features the vocabulary compares, carry its
    label. A primitive joins a segment with segments near it, so a grouping that holds many
    of its pairs across groups cannot make them agree more often than the nearest ones do:
    cross-style precision >= 0.85 with cross-style share >= 0.30 needs this well above 0.85.
    ``purity_matched_headroom``: 1 minus the best baseline's purity at the primitives'
    count; below 0.10, "purity at matched counts >= best baseline + 0.10" asks for a
    purity above 1.
    """
    baselines = ((summary.get("primitives") or {}).get("baselines") or {}).values()
    best = max((b["purity_matched"] for b in baselines if b.get("purity_matched") is not None), default=None)
    return {"cross_group_nearest_agreement": {str(k): knn_label_agreement(X, labels, groups, k) for k in (1, 3, 10)},
            "purity_matched_headroom": None if best is None else 1.0 - best}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_data_and_json_arguments(parser, "A folder of BVH files with a MANIFEST.tsv (default: ../shared/data).")
    parser.add_argument("--label-column", default="label")
    parser.add_argument("--group-column", default="style")
    parser.add_argument("--only", nargs="+", metavar="LABEL", help="Only takes with these labels.")
    parser.add_argument("--presets", nargs="+", default=["default", "sweep-and-prune", "seed"],
                        help="Configurations to derive with: default (the pdbv workflow as bundled), "
                             "sweep-and-prune (the default with the seed's grouping, its scale read from the data) "
                             "and/or bundled presets such as seed.")
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="STAGE.KEY=VALUE",
                        help="Change a setting of every configuration run, as `pdbv run --set` does, e.g. "
                             "--set evaluation.decoding=select (repeatable).")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--no-continuous", action="store_true", help="Skip continuous ST-Isomap.")
    args = parser.parse_args()
    data = Path(args.data) if args.data else SHARED
    t_start = time.perf_counter()
    manifest, files = labelled_files(data, args.label_column, args.group_column, args.only)
    print(f"{len(files)} labelled takes in {data} "
          f"({len({str(r[args.label_column]) for _, r in files})} labels, "
          f"{len({str(r[args.group_column]) for _, r in files})} values of {args.group_column})")
    result: dict = {"takes": len(files), "data": str(data)}
    with tempfile.TemporaryDirectory(prefix="pdbv-quality-") as tmp:
        cat = Catalog(Path(tmp) / "catalog", create=True)
        client = connect(None, args.workers)
        try:
            t0 = time.perf_counter()
            report = ingest_paths(cat, [p for p, _ in files], DATASET, manifest=manifest, client=client)
            if report.failed:
                raise SystemExit("ingest failed: " + "; ".join(e for _, e in report.failed[:3]))
            result["ingest_seconds"] = time.perf_counter() - t0
            runs = {}
            for preset in args.presets:
                sets = [f"evaluation.label_column={args.label_column}", f"evaluation.group_column={args.group_column}"]
                sets += CONFIG_SETS.get(preset, []) + args.sets
                wf = load_workflow("pdbv", sets, preset=None if preset in ("default", *CONFIG_SETS) else preset)
                t0 = time.perf_counter()
                run = run_workflow(cat, wf, DATASET, client=client)
                seconds = time.perf_counter() - t0
                art = next(s for s in run.slots if s.stage == "evaluation").outputs["scores"].artifact
                runs[preset] = {**art.metadata["summary"], "seconds": seconds}
                if preset == args.presets[0]:
                    X, seg_labels, seg_groups = vocabulary_segments(cat, run, args.label_column,
                                                                    args.group_column)
                    n_labels = len(set(seg_labels))
                    grid = np.unique(np.geomspace(n_labels, max(n_labels, len(X) // 2), 24).astype(int))
                    prim = runs[preset].get("primitives") or {}
                    counts = [*grid.tolist(), *([prim["count"]] if prim.get("count") else []),
                              *[m["count"] for m in (runs[preset].get("meta") or {}).get("levels", [])]]
                    result["grouping_bound"] = grouping_bound(X, seg_labels, counts)
                    result["goal_bounds"] = goal_bounds(X, seg_labels, seg_groups, runs[preset])
                    result["meta_order_spread"] = meta_order_spread(cat, run, args.label_column)
            if not args.no_continuous:
                result["continuous"] = continuous_scores(cat, args.label_column, 10)
        finally:
            disconnect(client)
        rows, labels, groups = [], [], []
        for art in sorted(Catalog(Path(tmp) / "catalog").ls(DATASET, kind="motion"), key=lambda a: a.name):
            motion = table_to_motion(Catalog(Path(tmp) / "catalog").read_table(art))
            view = feature_view(motion, joints=preset_joints(motion.skeleton, "body", motion.metadata),
                                include_root=False)
            rows.append(time_normalize(view.values, [Interval(art.name, 0, len(view.values))], 100)[0][0])
            labels.append(str(art.metadata.get(args.label_column)))
            groups.append(str(art.metadata.get(args.group_column)))
        peer = peer_classification(np.array(rows), np.array(labels), np.array(groups), 15)
    main_run = runs[args.presets[0]]
    result.update({k: v for k, v in main_run.items() if k not in ("takes",)})
    result["peer"] = {"name": "scikit-learn KNeighborsClassifier(1) on PCA(15) of time-normalised takes",
                      "accuracy": peer}
    result["presets"] = runs
    result["seconds"] = time.perf_counter() - t_start
    table = []
    for name, r in runs.items():
        p, c = r.get("primitives") or {}, r.get("classification") or {}
        b = p.get("baselines", {})
        table.append([name, f"{r['segments_per_take']:.1f}", p.get("count"), _f(p.get("purity")),
                      _f(b.get("pca", {}).get("purity_matched")), _f(b.get("isomap", {}).get("purity_matched")),
                      _f(p.get("chance_purity")), _f(p.get("cross_style_share")), _f(p.get("cross_style_precision")),
                      _f((r.get("meta") or {}).get("ari")), _f(c.get("vocabulary")), _f(c.get("nn_pca")),
                      _f(c.get("nn_pca_angles", c.get("nn_pca_positions"))),
                      _f(c.get("majority")), _f(peer), f"{r['seconds']:.1f}"])
    print_table(f"vocabulary quality ({args.label_column} against {args.group_column} held out)",
                ["config", "seg/take", "primitives", "purity", "PCA@n", "Isomap@n", "chance", "x-style",
                 "x-style prec", "meta ARI", "classify", "1-NN PCA", "1-NN other", "majority", "peer",
                 "derive s"], table)
    print("(1-NN PCA: on the features the vocabulary compares; 1-NN other: on the other kind, joint angles "
          "for positions and positions for angles; peer: scikit-learn on joint angles)")
    c = main_run.get("classification") or {}
    if c.get("vocabulary") is not None and peer:
        print(f"\nclassification ratio vocabulary / peer (scikit-learn 1-NN): {c['vocabulary'] / peer:.2f}")
    if "continuous" in result:
        cs = result["continuous"]
        print(f"continuous ST-Isomap, {cs['frames']} frames: cross-take 10-NN label agreement "
              f"{cs['knn_agreement']:.3f} (the seed's graph {cs['seed_knn_agreement']:.3f}) "
              f"vs PCA of the same windows {cs['pca_knn_agreement']:.3f} "
              f"(the raw windows {cs['raw_windows_knn_agreement']:.3f}; {cs['seconds']:.1f} s)")
    if "grouping_bound" in result:
        gb = result["grouping_bound"]
        best, pure = gb["best_ari"], gb["best_ari_at_purity_0.90"]
        p, meta = main_run.get("primitives") or {}, (main_run.get("meta") or {}).get("levels") or []
        print(f"grouping told the count ({gb['method']}): best ARI {best['ari']:.3f} at {best['groups']} groups "
              f"(purity {best['purity']:.3f}); at purity >= 0.90, "
              + (f"best ARI {pure['ari']:.3f} at {pure['groups']} groups" if pure else "no count reached it"))
        for name, count, purity, ari in [("primitives", p.get("count"), p.get("purity"), p.get("ari")),
                                         *[(f"meta level {m['level']}", m["count"], m["purity"], m["ari"])
                                           for m in meta]]:
            same = next((c for c in gb["curve"] if c["groups"] == count), None)
            if count and same:
                print(f"  {name}: {count} groups, purity {purity:.3f}, ARI {ari:.3f}; Ward at {count}: purity "
                      f"{same['purity']:.3f}, ARI {same['ari']:.3f}")
    _print_order_spread(result.get("meta_order_spread"))
    if "goal_bounds" in result:
        gb = result["goal_bounds"]
        near = ", ".join(f"{k}: {v:.3f}" for k, v in gb["cross_group_nearest_agreement"].items())
        print(f"nearest segments of another {args.group_column} with the same {args.label_column} (k: share): {near}")
        if gb["purity_matched_headroom"] is not None:
            print(f"purity left above the best baseline at the primitives' count: {gb['purity_matched_headroom']:.3f}")
    print(f"total {result['seconds']:.1f} s")
    write_json(args.json, result)


def _print_order_spread(spread: dict | None) -> None:
    for who, r in (("ours", spread["ours"]), ("networkx", spread["networkx"])) if spread else ():
        print(f"top meta level over {spread['orders']} Louvain node orders ({who}): ARI {r['ari_min']:.3f}-"
              f"{r['ari_max']:.3f} (mean {r['ari_mean']:.3f}), {r['groups_min']}-{r['groups_max']} behaviours; "
              f"at the highest modularity {r['best_modularity_ari']:.3f}")


def _f(value) -> str:
    return "n/a" if value is None else f"{value:.3f}"


if __name__ == "__main__":
    main()
