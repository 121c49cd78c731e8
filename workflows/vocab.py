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
        t = self.cat.read_table(f"{self.dataset}/{self.name}.{which}")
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

        found = trajectories_from_table(self.table("flowfields")).get(int(primitive))
        if found is None:
            raise NotFoundError(f"vocabulary {self.dataset}/{self.name} has no primitive {primitive}")
        return found

    def flowfield(self, primitive: int, **kwargs):
        """The primitive's flowfield forward model, rebuilt from the stored trajectories."""
        from pdbv.derive.vocabulary import Flowfield

        traj, _ = self.trajectories(primitive)
        return Flowfield(**kwargs).fit(traj)

    def export_bvh(self, primitive: int, folder: str | os.PathLike, samples: int = 5) -> list[Path]:
        """Write the primitive's exemplars (the source frames) and ``samples`` sampled
        trajectories as BVH files on the source skeleton; return the paths."""
        from pdbv.ingest import features_to_motion, motion_to_bvh, table_to_motion, write_bvh

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        import pyarrow.compute as pc

        exemplars = self.table("exemplars")
        exemplars = exemplars.filter(pc.equal(exemplars.column("primitive"), primitive)).to_pylist()
        if not exemplars:
            raise NotFoundError(f"vocabulary {self.dataset}/{self.name} has no primitive {primitive}")
        written = []
        motions = {}
        for k, ex in enumerate(exemplars):
            if ex["clip"] not in motions:
                motions[ex["clip"]] = table_to_motion(self.cat.read_table(f"{self.dataset}/{ex['clip']}.motion"))
            clip = motions[ex["clip"]].with_frames(slice(ex["start"], ex["end"]))
            path = folder / f"primitive{primitive}_exemplar{k}_{ex['clip']}_{ex['start']}-{ex['end']}.bvh"
            write_bvh(motion_to_bvh(clip), path)
            written.append(path)
        traj, kinds = self.trajectories(primitive)
        base = next(iter(motions.values()))
        mean_frames = float(np.mean([e["end"] - e["start"] for e in exemplars]))
        dof_names = self.metadata["dof_names"]
        for j, idx in enumerate(np.flatnonzero(kinds == "sample")[:samples]):
            rate = traj.shape[1] / max(mean_frames / base.frame_rate, 1e-6)
            motion = features_to_motion(traj[idx], dof_names, base, frame_rate=rate)
            path = folder / f"primitive{primitive}_sample{j}.bvh"
            write_bvh(motion_to_bvh(motion), path)
            written.append(path)
        return written
