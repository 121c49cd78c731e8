"""How good is a vocabulary? Scores of its groups and of classification against labels.

The seed judges its vocabularies by eye; these are the numbers a user needs to trust one on
data it has not seen:

- primitives (and each meta level) against activity labels: weighted purity, adjusted Rand
  index, chance purity (labels shuffled over the same group sizes), and which same-group
  pairs cross takes and styles, with the share of those that agree on the label;
- the same at a matched group count for baselines (PCA, spatial Isomap) embedding the same
  segments, since purity rises trivially with the number of groups;
- classification of whole takes with leave-one-group-out over a column such as ``style``:
  the vocabulary (re-derived on the training groups each time, its held-out segments
  compared in each kind of feature, and joint angles also by the shape of their motion,
  whose votes weigh as well as each classified the training groups, each held out in
  turn), the majority label, and a 1-nearest-neighbour on PCA of time-normalised takes.

Everything here is pure compute on arrays; labels are strings per segment or per take.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import DeriveError
from .grouping import adjusted_rand_index, sap_epsilon, sweep_and_prune, weighted_purity

VOTES = ("primitives", "exemplars")
# Every kind of feature decoding alone, their votes weighted by held-out accuracy.
ENSEMBLE = "ensemble"


@dataclass
class EvaluationParams:
    """How a vocabulary is scored.

    Attributes
    ----------
    label_column : str
        The manifest column that holds the activity label.
    group_column : str
        The manifest column classification leaves out one value of at a time (unseen styles).
    shuffles : int
        Label shuffles averaged for chance purity.
    pca_components : int
        Dimensions of the PCA baselines.
    take_length : int
        Samples per take for the 1-NN baseline (takes are time-normalised to it).
    decode_neighbors : int
        Training segments a segment decodes to in classification (the r-th nearest weighs
        1/r): 3 classified unseen styles better than 1 on both Bandai Namco streams
        (benchmarks/README.md).
    decoding : str
        What held-out segments are compared by when they decode. ``"ensemble"`` (the
        default): each kind of feature given (the vocabulary's own segment features and each
        other kind) decodes alone, with its views (``shape_views``) pooled into one vote,
        and their votes, as shares, add with a weight from how well that kind classified
        the training groups when each was held out in turn (:func:`samme_weight`; the
        training takes' labels alone). ``"select"`` picks, in each
        fold, one of those kinds or two together (each scaled by its RMS) by the same
        held-out groups (ties go to the vocabulary's own); or one of those names
        (``"positions"``, ``"angles"``, ``"positions+angles"``, ...). Held out by style,
        joint angles read the Bandai Namco gestures better and body-frame positions the
        locomotion; with several takes of each style, picking one per fold followed the
        noise of a few held-out takes, where the weighted vote held at or above the best
        1-NN baseline on every stream tried (benchmarks/README.md, session 18).
    votes : str
        What the training segments a held-out segment decodes to vote with: ``"exemplars"``,
        each one's own take's label (the vocabulary's exemplars as they are, without their
        grouping); ``"primitives"``, the label distribution of each one's primitive; or
        ``"select"``, chosen together with ``decoding`` by the same held-out training groups
        (ties go to the primitives). Held out by style on both Bandai Namco streams, the
        exemplars classified at least as well as the primitives in every feature that reads
        a stream, and choosing between them per fold cost takes (benchmarks/README.md).
    balance_posture : str
        The kinds of feature (comma-separated; ``""`` for none) whose segments are compared
        as their motion plus their mean pose, each weighed by its spread
        (:func:`~pdbv.derive.timenorm.balance_posture`): joint angles, whose mean is a
        posture a style bends. Not positions: their mean carries the pelvis's travel, what
        tells locomotion apart. Held out by style, angles so compared classified the Bandai
        Namco gestures 0.917 against 0.883 (benchmarks/README.md).
    shape_views : str
        The kinds of feature (comma-separated; ``""`` for none) also compared by the shape
        of their motion alone, each segment about its mean pose divided by its RMS
        (:func:`~pdbv.derive.timenorm.motion_shape`; ways named ``"<kind>-shape"``), so
        that neither a style's posture nor the size it gives a movement counts. In the
        ensemble a kind's two views vote as one member, each view weighted within it as the
        members are among themselves. Joint angles: not positions, whose size and travel
        tell a walk from a run. Held out by style, the ensemble with it classified the
        Bandai Namco gestures 0.917 against 0.883 without it, and rose on 7 of 10 real
        streams and repeated-take copies of them, fell by 1-2 takes on the other 3, and
        stayed at or above the best 1-NN baseline on all 10 (benchmarks/README.md, session
        19).
    threads : int
        Classification folds computed at a time (each re-derives a vocabulary).
    random_state : int
    """

    label_column: str = "label"
    group_column: str = "style"
    shuffles: int = 20
    pca_components: int = 15
    take_length: int = 100
    decode_neighbors: int = 3
    decoding: str = ENSEMBLE
    votes: str = "exemplars"
    balance_posture: str = "angles"
    shape_views: str = "angles"
    threads: int = 2
    random_state: int = 0


def _pairs(n: np.ndarray) -> float:
    n = np.asarray(n, dtype=np.float64)
    return float((n * (n - 1) / 2).sum())


def pair_shares(groups: np.ndarray, labels: np.ndarray, takes: np.ndarray, styles: np.ndarray | None = None
                ) -> dict:
    """Of the pairs of segments that share a group: the share from different takes, from
    different styles, and how many of each agree on the label (their precision).

    Parameters
    ----------
    groups, labels, takes : ndarray, shape (N,)
        Each segment's group, label and take.
    styles : ndarray, shape (N,), optional
        Each segment's style; without it the style shares are None.

    Returns
    -------
    dict
        ``pairs``, ``label_precision``, ``cross_take_share``, ``cross_take_precision``,
        ``cross_style_share``, ``cross_style_precision`` (None where there is no pair).
    """
    groups, labels, takes = np.asarray(groups), np.asarray(labels), np.asarray(takes)
    same = _count_pairs(groups)
    same_label = _count_pairs(groups, labels)
    out = {"pairs": same, "label_precision": same_label / same if same else None}
    for name, by in (("take", takes), ("style", styles)):
        if by is None:
            out[f"cross_{name}_share"] = out[f"cross_{name}_precision"] = None
            continue
        by = np.asarray(by)
        cross = same - _count_pairs(groups, by)
        cross_label = same_label - _count_pairs(groups, labels, by)
        out[f"cross_{name}_share"] = cross / same if same else None
        out[f"cross_{name}_precision"] = cross_label / cross if cross else None
    return out


def _count_pairs(*keys: np.ndarray) -> float:
    """Unordered pairs of items that agree on every key."""
    joined = np.array(["\x1f".join(map(str, row)) for row in zip(*keys, strict=True)])
    _, counts = np.unique(joined, return_counts=True)
    return _pairs(counts)


def chance_purity(groups: np.ndarray, labels: np.ndarray, shuffles: int = 20, random_state: int = 0) -> float:
    """Mean weighted purity with the labels shuffled over the same group sizes: what a
    grouping of that shape scores by chance."""
    rng = np.random.default_rng(random_state)
    labels = np.asarray(labels)
    return float(np.mean([weighted_purity(groups, rng.permutation(labels)) for _ in range(max(1, shuffles))]))


def group_scores(groups: np.ndarray, labels: np.ndarray, takes: np.ndarray, styles: np.ndarray | None = None,
                 shuffles: int = 20, random_state: int = 0) -> dict:
    """Count, purity, ARI, chance purity and pair shares of one grouping of labelled segments."""
    groups = np.asarray(groups)
    sizes = np.bincount(np.unique(groups, return_inverse=True)[1])
    return {"count": int(len(sizes)), "singletons": int((sizes == 1).sum()),
            "largest_share": float(sizes.max() / sizes.sum()),
            "purity": weighted_purity(groups, labels), "ari": adjusted_rand_index(groups, labels),
            "chance_purity": chance_purity(groups, labels, shuffles, random_state),
            **pair_shares(groups, labels, takes, styles)}


def groups_at_count(Y: np.ndarray, n_target: int, iterations: int = 40,
                    method: str = "sweep-and-prune") -> np.ndarray:
    """Groups of embedding ``Y (N, d)`` whose count is nearest ``n_target``, by the grouping
    ``method`` a vocabulary used (:class:`~pdbv.derive.grouping.PrimitiveGrouping`):
    sweep-and-prune by bisection on the separation (a fraction of the bounding-box
    diagonal), complete linkage by cutting its tree at that count."""
    if method == "complete-linkage":
        from scipy.cluster.hierarchy import fcluster

        from .grouping import complete_linkage_tree

        if len(Y) < 2:
            return np.zeros(len(Y), dtype=np.int64)
        return fcluster(complete_linkage_tree(Y), max(1, int(n_target)), criterion="maxclust") - 1
    if method != "sweep-and-prune":
        raise DeriveError(f"unknown grouping method {method!r}")
    lo, hi = 1e-5, 2.0
    best = sweep_and_prune(Y, sap_epsilon(Y, 0.01))
    for _ in range(iterations):
        mid = float(np.sqrt(lo * hi))
        labels = sweep_and_prune(Y, sap_epsilon(Y, mid))
        count = labels.max() + 1
        if abs(count - n_target) < abs(best.max() + 1 - n_target):
            best = labels
        if count == n_target:
            break
        lo, hi = (mid, hi) if count > n_target else (lo, mid)
    return best


def majority_classify(train_labels: Sequence, n_test: int) -> list:
    """The most common training label for every test item (ties: the first in sorted order)."""
    counts = Counter(train_labels)
    best = max(sorted(counts), key=lambda k: counts[k])
    return [best] * n_test


def nearest_neighbor_pca(train: np.ndarray, train_labels: Sequence, test: np.ndarray, n_components: int = 15
                         ) -> list:
    """1-NN on PCA (fit on the training rows) of fixed-length rows, e.g. time-normalised takes."""
    train, test = np.asarray(train, dtype=np.float64), np.asarray(test, dtype=np.float64)
    mean = train.mean(axis=0)
    k = max(1, min(n_components, len(train) - 1, train.shape[1]))
    _, _, vt = np.linalg.svd(train - mean, full_matrices=False)
    A, B = (train - mean) @ vt[:k].T, (test - mean) @ vt[:k].T
    d = ((B[:, None, :] - A[None, :, :]) ** 2).sum(-1)
    labels = np.asarray(train_labels)
    return labels[d.argmin(axis=1)].tolist()


def leave_one_group_out(groups: Sequence) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``(held-out value, train mask, test mask)`` over the distinct values of ``groups``,
    skipping values that would leave nothing to train on."""
    groups = np.asarray([str(g) for g in groups])
    return [(g, groups != g, groups == g) for g in sorted(set(groups)) if (groups != g).any()]


def accuracy(predicted: Sequence, truth: Sequence) -> float | None:
    truth = list(truth)
    return float(np.mean([p == t for p, t in zip(predicted, truth, strict=True)])) if truth else None


def knn_label_agreement(Y: np.ndarray, labels: np.ndarray, takes: np.ndarray, k: int = 10,
                        block: int | None = None) -> float:
    """Mean share of each point's ``k`` nearest points from other takes that carry its label:
    whether an embedding places the same activity together across takes.

    ``takes`` may be any grouping the neighbours must come from outside of (a style, for
    how often a segment's nearest segments of other styles share its label). Exact, by
    distances in row blocks of ``block`` rows (default: as many as 16 million distances
    hold, 128 MB): a tree would have to be asked for the largest take's size more than
    ``k``, and in hundreds of dimensions it searches no faster than the blocks.
    """
    from .isomap import pairwise_distances

    Y, labels, takes = np.asarray(Y, dtype=np.float64), np.asarray(labels), np.asarray(takes)
    if len(np.unique(takes)) < 2:
        raise DeriveError("kNN label agreement needs points of at least two takes")
    _, take_ids = np.unique(takes, return_inverse=True)
    take_ids = take_ids.ravel()
    block = block or max(1, 16_000_000 // max(len(Y), 1))
    shares = []
    for s in range(0, len(Y), block):
        e = min(len(Y), s + block)
        d = pairwise_distances(Y[s:e], Y)
        d[take_ids[s:e, None] == take_ids[None, :]] = np.inf
        others = np.isfinite(d).sum(axis=1)
        m = int(min(k, others.max()))
        nearest = np.argpartition(d, m - 1, axis=1)[:, :m]
        nearest_d = np.take_along_axis(d, nearest, 1)
        same = (labels[nearest] == labels[s:e, None]) & np.isfinite(nearest_d)
        shares.extend((same.sum(axis=1) / np.minimum(others, m))[others > 0].tolist())
    return float(np.mean(shares))


def evaluate_classification(take_rows: np.ndarray, take_labels: Sequence, take_groups: Sequence,
                            vocabulary: Callable[[np.ndarray, np.ndarray], Sequence] | None = None,
                            n_components: int = 15, threads: int = 1,
                            other_rows: dict[str, np.ndarray] | None = None) -> dict:
    """Leave-one-group-out accuracy of the vocabulary (``vocabulary(train_mask, test_mask)``
    returns the test takes' predicted labels, deriving from the training takes alone, or
    ``(labels, extra)``: ``extra["alternatives"]`` ({name: labels}) scores each as
    ``vocabulary_<name>``, its other entries go into the fold's record as they are) and
    of the majority and 1-NN-PCA baselines on ``take_rows`` (T, D), ``threads`` folds at a time
    (the results do not depend on it).

    ``other_rows`` ({name: (T, D')}) adds a 1-NN-PCA baseline per entry, ``nn_pca_<name>``
    (e.g. the same takes as joint angles when the vocabulary compares positions).

    Returns
    -------
    dict
        ``vocabulary``, ``majority``, ``nn_pca``, ``nn_pca_<name>`` (mean accuracy over
        held-out groups), ``folds`` (per held-out value: the accuracies and test count) and,
        with a vocabulary, ``confusion`` (its true against predicted labels over every
        fold, :func:`confusion_counts`).
    """
    labels = np.asarray(take_labels)
    nn_rows = {"nn_pca": np.asarray(take_rows), **{f"nn_pca_{k}": np.asarray(v) for k, v in (other_rows or {}).items()}}

    def score(split) -> dict:
        held_out, train, test = split
        truth = labels[test].tolist()
        fold = {"held_out": held_out, "takes": int(test.sum()),
                "majority": accuracy(majority_classify(labels[train].tolist(), int(test.sum())), truth)}
        for key, rows in nn_rows.items():
            fold[key] = accuracy(nearest_neighbor_pca(rows[train], labels[train], rows[test], n_components), truth)
        if vocabulary is not None:
            predicted = vocabulary(train, test)
            extra: dict = {}
            if isinstance(predicted, tuple):
                predicted, extra = predicted
                extra = dict(extra)
            fold["vocabulary"] = accuracy(list(predicted), truth)
            pairs[held_out] = list(zip(truth, [str(p) for p in predicted], strict=True))
            for name, alternative in extra.pop("alternatives", {}).items():
                fold[f"vocabulary_{name}"] = accuracy(list(alternative), truth)
            fold.update(extra)
        return fold

    pairs: dict = {}  # held-out group: (true, predicted) label of each of its takes
    splits = leave_one_group_out(take_groups)
    if threads > 1 and len(splits) > 1:
        # The folds are independent; BLAS, LAPACK and the graph searches release the GIL.
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=threads) as pool:
            folds = list(pool.map(score, splits))
    else:
        folds = [score(split) for split in splits]
    if not folds:
        raise DeriveError("classification needs at least two values of the group column")
    weights = np.array([f["takes"] for f in folds], dtype=np.float64)
    out = {"folds": folds}
    alternatives = sorted({k for f in folds for k in f if k.startswith("vocabulary_")})
    for key in ("vocabulary", *alternatives, "majority", *nn_rows):
        values = [f.get(key) for f in folds]
        out[key] = float(np.average(values, weights=weights)) if all(v is not None for v in values) else None
    if pairs:
        out["confusion"] = confusion_counts([p for f in folds for p in pairs[f["held_out"]]])
    return out


def confusion_counts(pairs: Sequence[tuple[str, str]]) -> dict:
    """How often each true label was read as each label: ``{"labels": [L], "counts": L x L
    (row: true, column: predicted)}``, the labels sorted."""
    labels = sorted({str(x) for pair in pairs for x in pair})
    at = {lab: k for k, lab in enumerate(labels)}
    counts = np.zeros((len(labels), len(labels)), dtype=np.int64)
    for true, predicted in pairs:
        counts[at[str(true)], at[str(predicted)]] += 1
    return {"labels": labels, "counts": counts.tolist()}


def primitive_deriver(method: str = "st-isomap", grouping: dict | None = None, **embedding_params
                      ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """``derive(X, clips) -> primitive labels``: the embedding and grouping a vocabulary was
    built with, to re-derive it on the training takes of each fold. ``grouping`` holds
    :class:`~pdbv.derive.grouping.PrimitiveGrouping`'s parameters (its defaults where absent);
    a scale given as ``auto`` is read again from each fold's data."""
    from .grouping import PrimitiveGrouping
    from .isomap import embed

    grouping = dict(grouping or {})

    def derive(X: np.ndarray, clips: np.ndarray) -> np.ndarray:
        Y = embed(method, X, clips, **embedding_params).embedding_
        return PrimitiveGrouping(**grouping).fit(Y).labels_

    return derive


def decode_by_primitives(train_segments: np.ndarray, train_primitives: np.ndarray, train_labels: Sequence,
                         segments: np.ndarray, lengths: Sequence, neighbors: int = 3) -> tuple[str, dict]:
    """The label of a take from the primitives its segments decode to.

    Each segment (a time-normalised row) decodes to the primitives of its ``neighbors``
    nearest training segments, the r-th nearest with weight 1/r; each primitive votes with its
    exemplars' label distribution, weighted by the segment's length in frames.

    Returns
    -------
    label : str
    votes : dict
        Label -> weight.
    """
    from .isomap import pairwise_distances

    d = pairwise_distances(np.asarray(segments, dtype=np.float64), np.asarray(train_segments, dtype=np.float64))
    return decode_by_distances(d, train_primitives, train_labels, lengths, neighbors)


def decode_by_distances(distances: np.ndarray, train_primitives: np.ndarray, train_labels: Sequence,
                        lengths: Sequence, neighbors: int = 3, votes: str = "primitives") -> tuple[str, dict]:
    """:func:`decode_by_primitives` from the distances (n, N_train) of a take's n segments
    to the N_train training segments, however they were compared.

    With ``votes="exemplars"`` each of the nearest training segments votes its own label
    instead of its primitive's label distribution."""
    train_labels = np.asarray(train_labels)
    if votes not in VOTES:
        raise DeriveError(f"votes {votes!r}: one of {', '.join(VOTES)}")
    # An exemplar voting its own label is a primitive of one.
    train_primitives = np.asarray(train_primitives) if votes == "primitives" else np.arange(len(train_labels))
    if neighbors < 1:
        raise DeriveError(f"neighbors must be at least 1, got {neighbors}")
    distances = np.asarray(distances)
    if train_labels.size == 0:
        raise DeriveError("nothing to decode against: no training segments")
    names, codes = np.unique(train_labels, return_inverse=True)
    _, member = np.unique(train_primitives, return_inverse=True)
    # Each primitive's label distribution; rows follow ``member``'s numbering.
    share = np.zeros((int(member.max()) + 1, len(names)))
    np.add.at(share, (member, codes), 1.0)
    share /= share.sum(axis=1, keepdims=True)
    nearest = nearest_columns(distances, neighbors)
    weight = np.asarray(lengths, dtype=np.float64)[:, None] / np.arange(1, nearest.shape[1] + 1)[None, :]
    tally = np.einsum("nk,nkl->l", weight, share[member[nearest]])
    # The first label (in sorted order) of the most votes, as ties were always broken.
    labels = names.tolist()
    return labels[int(np.argmax(tally))], {lab: float(v) for lab, v in zip(labels, tally, strict=True) if v > 0}


def nearest_columns(distances: np.ndarray, k: int) -> np.ndarray:
    """The columns of each row's ``k`` smallest ``distances (n, m)``, nearest first and ties
    to the lower column: the first ``k`` of a stable argsort, without sorting whole rows.

    Returns
    -------
    ndarray of int, shape (n, min(k, m))
    """
    d = np.asarray(distances)
    k = min(int(k), d.shape[1])
    if k >= d.shape[1] or k < 1:
        return np.argsort(d, axis=1, kind="stable")[:, :k]
    kth = np.partition(d, k - 1, axis=1)[:, k - 1]
    out = np.empty((len(d), k), dtype=np.int64)
    for i, row in enumerate(d):
        # Every column as near as the k-th, so that ties at the boundary go to the lower column.
        near = np.flatnonzero(row <= kth[i])
        out[i] = near[np.argsort(row[near], kind="stable")[:k]]
    return out


@dataclass
class Evaluation:
    """The scores of one vocabulary: long-form rows ``{scope, method, metric, value}``, the
    classification folds, and the same as a nested summary (what benchmarks report)."""

    rows: list
    folds: list
    summary: dict


def evaluate_vocabulary(segments: np.ndarray, segment_takes: np.ndarray, segment_lengths: np.ndarray,
                        embedding: np.ndarray, levels: Sequence[np.ndarray], take_names: Sequence[str],
                        take_labels: Sequence, take_groups: Sequence, take_rows: np.ndarray,
                        derive: Callable[[np.ndarray, np.ndarray], np.ndarray],
                        params: EvaluationParams | None = None,
                        other_take_rows: dict[str, np.ndarray] | None = None,
                        other_segments: dict[str, np.ndarray] | None = None,
                        segment_features: str = "segments", segment_length: int | None = None,
                        grouping_method: str = "sweep-and-prune",
                        max_neighbors_per_clip: int | None = None) -> Evaluation:
    """Score a vocabulary against take labels (see the module docstring).

    Parameters
    ----------
    segments : ndarray, shape (N, l*D)
        The time-normalised segments the vocabulary was derived from.
    segment_takes : ndarray, shape (N,)
        Each segment's take (an index into ``take_names``).
    segment_lengths : ndarray, shape (N,)
        Frames.
    embedding : ndarray, shape (N, d)
        The vocabulary's segment embedding.
    levels : list of ndarray, shape (N,)
        Primitive labels, then each meta level's.
    take_names, take_labels, take_groups : sequence, length T
        Labels and group values (``None`` or ``""`` where a take has none).
    take_rows : ndarray, shape (T, L*D)
        Time-normalised whole takes in the segments' features (the 1-NN baseline).
    derive : callable
        ``derive(X, clips) -> primitive labels``, re-run on each fold's training takes
        (:func:`primitive_deriver`).
    other_take_rows : {name: ndarray, shape (T, L*D')}, optional
        The same takes in other features, one more 1-NN baseline each (``nn_pca_<name>``).
    other_segments : {name: ndarray, shape (N, l*D')}, optional
        The same segments in other features: what classification may decode by
        (``params.decoding``), each scored beside as ``vocabulary_<name>``.
    segment_features : str
        The name of the features ``segments`` are in (``"positions"``, ``"angles"``).
    segment_length : int, optional
        Samples per segment (the rows' layout): needed where ``params.balance_posture`` or
        ``params.shape_views`` names a kind of feature given.
    grouping_method : str
        How the primitives were grouped: the baselines at matched counts are grouped alike.
    max_neighbors_per_clip : int, optional
        The vocabulary's embedding's cap on neighbours from one take
        (:class:`~pdbv.derive.isomap.SegmentedSTIsomap`): the spatial-Isomap baseline's graph
        is built alike.
    """
    params = params or EvaluationParams()
    shaped = _kinds(params.shape_views)
    ways = decoding_names(segment_features, other_segments, shaped)
    if params.decoding not in (ENSEMBLE, "select", *ways):
        raise DeriveError(f"decoding {params.decoding!r}: one of {ENSEMBLE}, select, {', '.join(ways)}")
    if params.votes != "select" and params.votes not in VOTES:
        raise DeriveError(f"votes {params.votes!r}: one of select, {', '.join(VOTES)}")
    balanced = _kinds(params.balance_posture)
    for option, named in (("balance_posture", balanced), ("shape_views", shaped)):
        if segment_length is None and set(named) & {segment_features, *(other_segments or {})}:
            raise DeriveError(f"{option} {getattr(params, option)!r} needs segment_length (samples per segment)")
    segment_takes = np.asarray(segment_takes)
    n_takes = len(take_names)
    labels_t = np.array(["" if v is None else str(v) for v in take_labels])
    groups_t = np.array(["" if v is None else str(v) for v in take_groups])
    per_take = np.bincount(segment_takes, minlength=n_takes)
    summary: dict = {"takes": n_takes, "segments": int(len(segments)),
                     "segments_per_take": float(per_take.mean()) if n_takes else 0.0,
                     "labelled_takes": int((labels_t != "").sum())}
    rows = [{"scope": "segments", "method": "", "metric": "per_take", "value": summary["segments_per_take"]}]
    labelled = labels_t[segment_takes] != ""
    if labelled.sum() < 2 or len(set(labels_t[labels_t != ""])) < 2:
        summary["warning"] = "fewer than two labels among the takes: only segment counts are scored"
        return Evaluation(rows, [], summary)
    seg_labels = labels_t[segment_takes][labelled]
    seg_groups = groups_t[segment_takes][labelled]
    seg_groups = seg_groups if (seg_groups != "").all() else None
    seg_takes = segment_takes[labelled]
    score = dict(shuffles=params.shuffles, random_state=params.random_state)
    prim = np.asarray(levels[0])[labelled]
    primitives = group_scores(prim, seg_labels, seg_takes, seg_groups, **score)
    baselines = {}
    for name, Y in _baseline_embeddings(segments, segment_takes, params, max_neighbors_per_clip).items():
        matched = groups_at_count(Y, primitives["count"], method=grouping_method)[labelled]
        baselines[name] = {"purity_matched": weighted_purity(matched, seg_labels),
                           "ari_matched": adjusted_rand_index(matched, seg_labels),
                           "count_matched": int(len(np.unique(matched)))}
    primitives["baselines"] = baselines
    primitives["baselines_grouping"] = grouping_method
    summary["primitives"] = primitives
    rows += _rows("primitives", "vocabulary", primitives)
    for name, b in baselines.items():
        rows += _rows("primitives", name, b)
    meta = [{"level": k + 1, **group_scores(np.asarray(lv)[labelled], seg_labels, seg_takes, seg_groups, **score)}
            for k, lv in enumerate(levels) if k > 0]
    summary["meta"] = {"levels": meta, "ari": meta[-1]["ari"] if meta else None}
    for m in meta:
        rows += _rows("meta", f"level{m['level']}", m)
    takes_ok = (labels_t != "") & (groups_t != "")
    if len(set(groups_t[takes_ok])) >= 2:
        decodings = decoding_distances(segments, segment_features, other_segments, balanced, segment_length, shaped)
        classification = _classify(decodings, segments, segment_takes, segment_lengths, labels_t, groups_t, takes_ok,
                                   np.asarray(take_rows), derive, params, other_take_rows)
        summary["classification"] = {k: v for k, v in classification.items() if k != "folds"}
        summary["classification"]["decoding"] = dict(Counter(f["decoding"] for f in classification["folds"]))
        summary["classification"]["votes"] = dict(Counter(f["votes"] for f in classification["folds"]))
        summary["classification"]["chosen"] = dict(Counter(way_name(f["decoding"], f["votes"])
                                                           for f in classification["folds"]))
        summary["classification"]["group_column"] = params.group_column
        for prefix, key in (("weight_", "weights"), ("view_weight_", "view_weights")):
            kinds = sorted({k for f in classification["folds"] for k in f if k.startswith(prefix)})
            summary["classification"][key] = {k[len(prefix):]: float(np.mean([f[k] for f in classification["folds"]]))
                                              for k in kinds}
        rows += [{"scope": "classification", "method": k, "metric": "accuracy", "value": v}
                 for k, v in summary["classification"].items() if isinstance(v, float)]
        confusion = summary["classification"].get("confusion") or {"labels": [], "counts": []}
        # scope "confusion": method the true label, metric the label it was read as.
        rows += [{"scope": "confusion", "method": true, "metric": read, "value": float(n)}
                 for true, row in zip(confusion["labels"], confusion["counts"], strict=True)
                 for read, n in zip(confusion["labels"], row, strict=True) if n]
        folds = classification["folds"]
    else:
        folds = []
        summary["classification"] = None
    return Evaluation(rows, folds, summary)


def _kinds(option: str) -> list[str]:
    """The kinds of feature a comma-separated option names."""
    return [k.strip() for k in option.split(",") if k.strip()]


def _rows(scope: str, method: str, values: dict) -> list:
    return [{"scope": scope, "method": method, "metric": k, "value": float(v)}
            for k, v in values.items() if isinstance(v, (int, float)) and not isinstance(v, bool) and k != "level"]


def _baseline_embeddings(segments: np.ndarray, clips: np.ndarray, params: EvaluationParams,
                         max_neighbors_per_clip: int | None = None) -> dict:
    """The baselines' embeddings of the same segments: PCA and spatial Isomap (components
    linked and neighbours capped per take, as ours are, so that the graph is not what
    separates them)."""
    from .isomap import PCAEmbedding, SpatialIsomap

    k = min(params.pca_components, len(segments) - 1)
    isomap = SpatialIsomap(n_components=k, max_neighbors_per_clip=max_neighbors_per_clip)
    return {"pca": PCAEmbedding(k).fit(segments, clips).embedding_,
            "isomap": isomap.fit(segments, clips).embedding_}


SHAPE_SUFFIX = "-shape"


def shape_name(kind: str) -> str:
    """The name of ``kind``'s segments compared by the shape of their motion alone."""
    return kind + SHAPE_SUFFIX


def decoding_names(name: str, others: dict | None = None, shaped: Sequence[str] = ()) -> list[str]:
    """The ways classification may compare segments in ``name``'s features and ``others``':
    each alone, then each other kind together with ``name``'s (``"<name>+<other>"``), then
    the shape of the motion of each kind named in ``shaped`` (``"<kind>-shape"``)."""
    others = list(others or {})
    return [name, *others, *(f"{name}+{o}" for o in others),
            *(shape_name(k) for k in (name, *others) if k in shaped)]


def decoding_distances(segments: np.ndarray, name: str, others: dict[str, np.ndarray] | None = None,
                       balanced: Sequence[str] = (), length: int | None = None,
                       shaped: Sequence[str] = ()) -> dict[str, np.ndarray]:
    """Distances (N, N) between the segments in each of the ways classification may compare
    them (:func:`decoding_names`): ``segments`` (N, D) as ``name``, each of ``others``
    ({name: (N, D')}), and each of those together with ``segments`` as ``"<name>+<other>"``
    (each kind divided by its RMS so that neither outweighs the other by its units). The
    kinds named in ``balanced`` are compared as motion plus mean pose
    (:func:`~pdbv.derive.timenorm.balance_posture`), those in ``shaped`` also by the shape
    of their motion alone (:func:`~pdbv.derive.timenorm.motion_shape`), both from rows of
    ``length`` samples."""
    from .isomap import pairwise_distances
    from .timenorm import balance_posture, motion_shape

    kinds = {name: segments, **(others or {})}
    arrays, shapes = {}, {}
    for kind, X in kinds.items():
        X = np.asarray(X, dtype=np.float64)
        if len(X) != len(segments):
            raise DeriveError(f"{kind}: {len(X)} segments, expected {len(segments)}")
        if (kind in balanced or kind in shaped) and length is None:
            raise DeriveError(f"{kind}: comparing motion and posture needs the samples per segment")
        if kind in shaped:
            shapes[shape_name(kind)] = motion_shape(X, length)
        if kind in balanced:
            X = balance_posture(X, length)
        arrays[kind] = X
    own = arrays[name]
    out = {name: pairwise_distances(own, own)}
    for other in others or {}:
        X = arrays[other]
        out[other] = pairwise_distances(X, X)
        scale = [max(float(np.sqrt(np.mean(A ** 2))), 1e-12) for A in (own, X)]
        out[f"{name}+{other}"] = np.sqrt((out[name] / scale[0]) ** 2 + (out[other] / scale[1]) ** 2)
    for view, X in shapes.items():
        out[view] = pairwise_distances(X, X)
    # Single precision halves the memory of these N x N tables; only their order is used.
    return {k: out[k].astype(np.float32) for k in decoding_names(name, others, shaped)}


def _take_votes(D: np.ndarray, train_rows: np.ndarray, primitives: np.ndarray, seg_labels: np.ndarray,
                segment_takes: np.ndarray, lengths: np.ndarray, takes: Sequence[int], neighbors: int,
                votes: str) -> list[dict]:
    """Each take's label votes ({label: weight}) decoded against the segments ``train_rows``
    (their primitives and labels)."""
    out = []
    for t in takes:
        rows = np.flatnonzero(segment_takes == t)
        out.append(decode_by_distances(D[np.ix_(rows, train_rows)], primitives, seg_labels, lengths[rows],
                                       neighbors, votes)[1])
    return out


def _winner(votes: dict) -> str:
    """The label with the most votes (ties to the first in sorted order, as
    :func:`decode_by_distances` breaks them)."""
    return max(sorted(votes), key=lambda k: votes[k])


def samme_weight(right: int, total: int, n_labels: int) -> float:
    """The say of one classifier in a weighted vote, from how many of ``total`` held-out
    cases it got ``right`` among ``n_labels`` labels: SAMME's ln(acc / (1 - acc)) +
    ln(n_labels - 1) (Zhu, Zou, Rosset and Hastie 2009, multi-class AdaBoost), 0 for one no
    better than chance. The accuracy is (right + 0.5) / (total + 1), so that a perfect or a
    hopeless record gives a finite weight."""
    if total < 1 or n_labels < 2:
        return 1.0
    acc = (right + 0.5) / (total + 1)
    return max(float(np.log(acc / (1 - acc)) + np.log(n_labels - 1)), 0.0)


def pool_votes(votes: Sequence[dict], weights: Sequence[float]) -> dict:
    """Several decodings of one take as one: each decoding's votes ({label: weight}) as
    shares of its total, added with its weight ({label: weighted share})."""
    total: Counter = Counter()
    for tally, w in zip(votes, weights, strict=True):
        mass = sum(tally.values())
        for label, v in tally.items():
            total[label] += w * v / mass if mass > 0 else 0.0
    return dict(total)


def combine_votes(votes: Sequence[dict], weights: Sequence[float]) -> str:
    """The label of a weighted vote of several decodings of one take (:func:`pool_votes`)."""
    return _winner(pool_votes(votes, weights))


def way_name(decoding: str, votes: str) -> str:
    """The name classification scores one way of decoding under (``vocabulary_<name>``):
    the features, with ``_exemplars`` where the exemplars vote their own labels."""
    return decoding if votes == "primitives" else f"{decoding}_{votes}"


def way_text(name: str) -> str:
    """A way's name (:func:`way_name`) as a reader sees it: ``"angles (exemplars vote)"``."""
    features, _, votes = name.partition("_")
    return f"{features} ({votes} vote)" if votes else features


def describe_choices(classification: dict) -> str:
    """What the folds of a classification summary chose, most often first, e.g.
    ``"angles (exemplars vote) in 13, angles in 2 folds"``, and the ensemble's mean weights
    where it was chosen (``"ensemble (exemplars vote) in 15 folds; weights positions 1.20,
    angles 2.30 (views angles 1.50, angles-shape 2.10)"``: the members, then the views pooled
    within a member); empty without choices."""
    chosen = classification.get("chosen") or {}
    if not chosen:
        return ""
    text = ", ".join(f"{way_text(k)} in {n}" for k, n in sorted(chosen.items(), key=lambda kv: (-kv[1], kv[0])))
    text += " folds"
    weights = classification.get("weights") or {}
    views = classification.get("view_weights") or {}
    if (weights or views) and any(k.startswith(ENSEMBLE) for k in chosen):
        text += "; weights " + ", ".join(f"{k} {w:.2f}" for k, w in (weights or views).items())
        if weights and views:
            text += " (views " + ", ".join(f"{k} {w:.2f}" for k, w in views.items()) + ")"
    return text


def _classify(decodings: dict, segments, segment_takes, segment_lengths, labels_t, groups_t, takes_ok, take_rows,
              derive, params: EvaluationParams, other_take_rows: dict | None) -> dict:
    index = np.flatnonzero(takes_ok)
    own = next(iter(decodings))
    lengths = np.asarray(segment_lengths)
    seg_labels_all = labels_t[segment_takes]
    voters = list(VOTES) if params.votes == "select" else [params.votes]
    ways = [(k, v) for k in decodings for v in VOTES]
    # The kinds of feature each compared alone (not their combinations): the ensemble's
    # members, each voting with its views (itself, and its motion's shape where asked).
    singles = [k for k in decodings if k == own or f"{own}+{k}" in decodings]
    families = {k: [k, *([shape_name(k)] if shape_name(k) in decodings else [])] for k in singles}
    views = [v for vs in families.values() for v in vs]

    def vocabulary(train: np.ndarray, test: np.ndarray) -> tuple:
        train_takes = index[train]
        sel = np.isin(segment_takes, train_takes)
        rows = np.flatnonzero(sel)
        prim = derive(segments[sel], segment_takes[sel])

        def votes_of(way: tuple, takes, keep: np.ndarray | None = None) -> list[dict]:
            r = rows if keep is None else rows[keep]
            p = prim if keep is None else prim[keep]
            return _take_votes(decodings[way[0]], r, p, seg_labels_all[r], segment_takes, lengths, takes,
                               params.decode_neighbors, way[1])

        held_groups = np.unique(groups_t[train_takes])

        def inner_votes(candidates: list) -> tuple[dict, np.ndarray]:
            # Each training group held out in turn, decoded by the others' segments alone.
            votes: dict = {way: [] for way in candidates}
            truth = []
            for g in held_groups:
                held = train_takes[groups_t[train_takes] == g]
                keep = ~np.isin(segment_takes[rows], held)
                truth += list(labels_t[held])
                for way in candidates:
                    votes[way] += votes_of(way, held, keep)
            return votes, np.asarray(truth)

        def right(votes: list[dict]) -> int:
            return int(np.sum(np.asarray([_winner(v) for v in votes]) == truth))

        several = len(held_groups) >= 2  # something to hold out within the training takes
        scored = [w for w in ways if w[1] in voters and (w[0] in views or params.decoding == "select")]
        inner_by_way, truth = inner_votes(scored) if several else ({}, np.asarray([]))
        inner = {way: right(v) for way, v in inner_by_way.items()}
        test_votes = {way: votes_of(way, index[test]) for way in ways}
        predicted = {way_name(*way): [_winner(v) for v in test_votes[way]] for way in ways}
        n_labels = len(np.unique(labels_t[train_takes]))
        n_test = int(test.sum())

        def weigh(rights: list[int]) -> list[float]:
            # How well each classified the held-out training groups; none better than
            # chance: an equal say.
            w = [samme_weight(r, len(train_takes), n_labels) if several else 1.0 for r in rights]
            return w if any(x > 0 for x in w) else [1.0] * len(w)

        # The ensemble: each view with its better vote where the votes are chosen; a kind's
        # views pooled into one member, the members pooled, each weighted by how well it
        # classified the held-out training groups.
        extra: dict = {"alternatives": predicted}
        member_inner, member_test, view_ways = {}, {}, []
        for kind, kind_views in families.items():
            ways_k = [max(((v, vote) for vote in voters), key=lambda w: (inner.get(w, 0), w[1] == "primitives"))
                      for v in kind_views]
            view_ways += ways_k
            wk = weigh([inner.get(w, 0) for w in ways_k])
            if len(ways_k) > 1:
                extra.update({f"view_weight_{w[0]}": float(x) for w, x in zip(ways_k, wk, strict=True)})
            member_inner[kind] = [pool_votes([inner_by_way[w][i] for w in ways_k], wk) for i in range(len(truth))]
            member_test[kind] = [pool_votes([test_votes[w][i] for w in ways_k], wk) for i in range(n_test)]
        weights = weigh([right(member_inner[k]) for k in families])
        ensemble = [combine_votes([member_test[k][i] for k in families], weights) for i in range(n_test)]
        vote_of_members = view_ways[0][1] if len({w[1] for w in view_ways}) == 1 else "mixed"
        # One view of one kind alone is no ensemble: it is named as itself.
        member_way = (ENSEMBLE, vote_of_members) if len(view_ways) > 1 else view_ways[0]
        predicted[way_name(*member_way)] = ensemble
        if len(families) > 1:
            extra.update({f"weight_{k}": float(x) for k, x in zip(families, weights, strict=True)})
        if params.decoding == ENSEMBLE:
            return ensemble, {"decoding": member_way[0], "votes": member_way[1], **extra}
        kinds = list(decodings) if params.decoding == "select" else [params.decoding]
        candidates = [(k, v) for k in kinds for v in voters]
        if len(candidates) > 1 and not several:
            # Nothing to hold out within the training takes: the vocabulary's own way.
            candidates = [min(candidates, key=lambda w: (w[0] != own, w[1] != "primitives"))]
        if len(candidates) > 1:
            candidates = [max(candidates, key=lambda w: (inner[w], w[0] == own, w[1] == "primitives"))]
        chosen = candidates[0]
        return predicted[way_name(*chosen)], {"decoding": chosen[0], "votes": chosen[1], **extra}

    others = {k: np.asarray(v)[index] for k, v in (other_take_rows or {}).items()}
    return evaluate_classification(take_rows[index], labels_t[index], groups_t[index], vocabulary,
                                   params.pca_components, params.threads, others)
