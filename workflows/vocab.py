"""Vocabularies in the catalog: the Python API behind ``pdbv vocab``.

A vocabulary is the set of tables one ``build_vocabulary`` stage wrote into a dataset
(``<stage>.primitives``, ``.exemplars``, ``.transitions``, ``.meta_levels``,
``.flowfields``, ``.report``). :class:`VocabularyRef` reads them back as Arrow tables or
pandas frames, rebuilds a primitive's flowfield model, and exports exemplars and sampled
trajectories as BVH on the source skeleton.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pdbv.catalog import Catalog, NotFoundError

from .runner import artifact_name_parts

TABLES = ("primitives", "exemplars", "transitions", "meta_levels", "flowfields")


def list_vocabularies(cat: Catalog, dataset: str | None = None) -> list[dict]:
    """Every vocabulary (latest version) with its dataset, stage name and primitive count."""
    out = []
    for art in cat.ls(dataset, kind="vocabulary"):
        if art.metadata.get("table") != "primitives":
            continue
        stage = artifact_name_parts(art.name, art.member)[1]
        out.append(dict(dataset=art.dataset, name=stage, version=art.version, primitives=art.metadata.get("primitives"),
                        segmentation=art.metadata.get("segmentation"), embedding=art.metadata.get("embedding_method"),
                        created=art.created, run_id=art.run_id))
    return out


class VocabularyRef:
    """One vocabulary of a dataset.

    Parameters
    ----------
    cat : Catalog
    dataset : str
    name : str
        The workflow stage that built it (``vocabulary`` in the bundled ``pdbv`` workflow).
    """

    def __init__(self, cat: Catalog, dataset: str, name: str = "vocabulary"):
        self.cat, self.dataset, self.name = cat, dataset, name
        self._motions: dict = {}
        self._tables: dict = {}
        self._trajectories: dict | None = None
        try:
            self.primitives_artifact = cat.get(f"{dataset}/{name}.primitives")
        except NotFoundError:
            raise NotFoundError(f"no vocabulary {name!r} in dataset {dataset!r} (run `pdbv run pdbv -d {dataset}`)") from None

    @property
    def metadata(self) -> dict:
        return self.primitives_artifact.metadata

    def table(self, which: str, as_pandas: bool = False):
        """One of the vocabulary's tables (``primitives``, ``exemplars``, ``transitions``,
        ``meta_levels``, ``flowfields``) as a pyarrow Table (or a pandas DataFrame)."""
        if which not in TABLES:
            raise ValueError(f"unknown vocabulary table {which!r} (tables: {', '.join(TABLES)})")
        if which not in self._tables:  # read once per object: the flowfields run to megabytes
            self._tables[which] = self.cat.read_table(f"{self.dataset}/{self.name}.{which}")
        t = self._tables[which]
        return t.to_pandas() if as_pandas else t

    def primitives(self, as_pandas: bool = False):
        return self.table("primitives", as_pandas)

    def transitions(self, as_pandas: bool = False):
        return self.table("transitions", as_pandas)

    def report_location(self) -> str:
        return self.cat.location(f"{self.dataset}/{self.name}.report")

    def trajectories(self, primitive: int) -> tuple[np.ndarray, np.ndarray]:
        """A primitive's stored flowfield trajectories (T, steps, D) and their kinds."""
        from pdbv.derive.vocabulary import trajectories_from_table

        if self._trajectories is None:  # every primitive's at once: parsing the table is the cost
            self._trajectories = trajectories_from_table(self.table("flowfields"))
        found = self._trajectories.get(int(primitive))
        if found is None:
            raise NotFoundError(f"vocabulary {self.dataset}/{self.name} has no primitive {primitive}")
        return found

    def flowfield(self, primitive: int, **kwargs):
        """The primitive's flowfield forward model, rebuilt from the stored trajectories."""
        from pdbv.derive.vocabulary import Flowfield

        traj, _ = self.trajectories(primitive)
        return Flowfield(**kwargs).fit(traj)

    def source_motion(self, clip: str):
        """The dataset's motion ``clip`` (read once per vocabulary object)."""
        from pdbv.ingest import table_to_motion

        if clip not in self._motions:
            self._motions[clip] = table_to_motion(self.cat.read_table(f"{self.dataset}/{clip}.motion"))
        return self._motions[clip]

    def exemplar_motions(self, primitive: int) -> list[tuple[dict, object]]:
        """The primitive's exemplars: (exemplar row: ``clip``, ``start``, ``end``..., the
        source frames as a :class:`~pdbv.ingest.Motion`), in the table's order."""
        import pyarrow.compute as pc

        exemplars = self.table("exemplars")
        exemplars = exemplars.filter(pc.equal(exemplars.column("primitive"), primitive)).to_pylist()
        if not exemplars:
            raise NotFoundError(f"vocabulary {self.dataset}/{self.name} has no primitive {primitive}")
        return [(ex, self.source_motion(ex["clip"]).with_frames(slice(ex["start"], ex["end"]))) for ex in exemplars]

    def sample_motions(self, primitive: int, exemplars: list[tuple[dict, object]], samples: int = 5) -> list:
        """Up to ``samples`` of the primitive's sampled flowfield trajectories as motions on
        its exemplars' skeleton, played over the exemplars' mean duration."""
        from pdbv.ingest import features_to_motion

        traj, kinds = self.trajectories(primitive)
        base = self.source_motion(exemplars[0][0]["clip"])  # joints outside the DOF keep its first frame
        mean_frames = float(np.mean([ex["end"] - ex["start"] for ex, _ in exemplars]))
        rate = traj.shape[1] / max(mean_frames / base.frame_rate, 1e-6)
        return [features_to_motion(traj[idx], self.metadata["dof_names"], base, frame_rate=rate)
                for idx in np.flatnonzero(kinds == "sample")[:samples]]

    def export_bvh(self, primitive: int, folder: str | os.PathLike, samples: int = 5) -> list[Path]:
        """Write the primitive's exemplars (the source frames) and ``samples`` sampled
        trajectories as BVH files on the source skeleton; return the paths."""
        from pdbv.ingest import motion_to_bvh, write_bvh

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        exemplars = self.exemplar_motions(primitive)
        written = []
        for k, (ex, clip) in enumerate(exemplars):
            path = folder / f"primitive{primitive}_exemplar{k}_{ex['clip']}_{ex['start']}-{ex['end']}.bvh"
            write_bvh(motion_to_bvh(clip), path)
            written.append(path)
        for j, motion in enumerate(self.sample_motions(primitive, exemplars, samples)):
            path = folder / f"primitive{primitive}_sample{j}.bvh"
            write_bvh(motion_to_bvh(motion), path)
            written.append(path)
        return written
