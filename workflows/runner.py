"""The dask runner: binds workflow stages to catalog artifacts and runs them as dask tasks.

How a run goes:

1. The plan: every stage gets one *slot* per member it fans out over (or one slot for a
   gather), with the slots it depends on. Members come from the dataset (or the files
   given to ``pdbv ingest``) and flow down ``for_each`` edges.
2. A slot whose inputs are known gets its task key: the sha256 of (stage, stage code
   version, parameters, input digests, dataset, output names). A key the catalog has seen
   finish is a cache hit: no task runs. Otherwise the slot is submitted to dask with the
   input *digests*, never the arrays.
3. On a worker, :func:`execute_task` reads its inputs from the object store, calls the
   stage function, writes the outputs as objects and returns their descriptors.
4. The driver (only it touches SQLite) commits each finished task's artifacts, lineage,
   task record and memo in one transaction, then submits the slots that became ready.

A failed task fails the run with its stage name and error (after the tasks already
running have finished and been committed); with ``keep_going`` the other slots go on.
A rerun resumes: finished tasks are cache hits.
"""

from __future__ import annotations

import fnmatch
import importlib
import logging
import os
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, Any

from pdbv.catalog import Artifact, ArtifactSpec, Catalog, CatalogError, canonical_json, sha256_bytes
from pdbv.catalog.core import HEARTBEAT_S, utcnow

from .codecs import codec
from .errors import RunFailed, WorkflowError
from .registry import Output, StageContext, get_stage

if TYPE_CHECKING:
    from .spec import Workflow

log = logging.getLogger("pdbv.run")
# How long a run on an existing dask cluster waits for its first worker before giving up.
WORKER_TIMEOUT_S = 120.0


@dataclass
class Item:
    """One input of a task: an artifact in the catalog, or a source file still to register."""

    member: str | None
    kind: str
    digest: str
    size: int
    name: str
    metadata: dict = field(default_factory=dict)
    artifact: Artifact | None = None
    pending: ArtifactSpec | None = None

    def payload(self) -> dict:
        return dict(member=self.member, kind=self.kind, digest=self.digest, name=self.name,
                    metadata=self.metadata)


@dataclass
class Slot:
    """One task of the plan: a stage applied to one member (or to all, for a gather)."""

    stage: str
    member: str | None
    deps: list = field(default_factory=list)
    status: str = "waiting"  # waiting, cached, running, done, failed, skipped
    key: str | None = None
    outputs: dict = field(default_factory=dict)
    inputs: dict = field(default_factory=dict)
    seconds: float | None = None
    error: str | None = None
    attempts: int = 0
    new: bool = False  # the commit created a version (not only found identical ones)
    traceback: str | None = None  # of a failure, as raised on the worker (printed by --debug)
    base: str | None = None              # the member a frame batch belongs to
    frames: tuple[int, int] | None = None

    @property
    def id(self) -> tuple[str, str | None]:
        return (self.stage, self.member)

    @property
    def label(self) -> str:
        return f"{self.stage}[{self.member}]" if self.member else self.stage


@dataclass
class RunResult:
    """What a run (or a dry run) did."""

    run_id: int | None
    workflow: str
    dataset: str
    status: str
    slots: list
    dry_run: bool = False
    seconds: float = 0.0

    def count(self, status: str) -> int:
        return sum(1 for s in self.slots if s.status == status)

    @property
    def ran(self) -> int:
        return self.count("done")

    @property
    def cached(self) -> int:
        return self.count("cached")

    @property
    def failed(self) -> list:
        return [s for s in self.slots if s.status == "failed"]

    def warnings(self) -> list[tuple]:
        """``(slot, artifact, text)`` for every warning a stage put in its outputs' metadata
        (``metadata["warnings"]``: frames skipped, a subject out of view), cached ones too."""
        found = []
        for s in self.slots:
            for item in s.outputs.values():
                if item.artifact is not None:
                    found.extend((s, item.artifact, w) for w in item.artifact.metadata.get("warnings") or [])
        return found

    def outputs(self, stage: str) -> list[Artifact]:
        """The artifacts the slots of ``stage`` produced (or found cached), by member."""
        arts = []
        for s in self.slots:
            if s.stage == stage:
                arts.extend(i.artifact for i in s.outputs.values() if i.artifact is not None)
        return arts


Progress = Callable[[str, Slot, "RunResult | None"], None]


# -- on the worker -------------------------------------------------------------------------

@lru_cache(maxsize=8)
def _store(url: str):
    from pdbv.catalog import open_object_store

    return open_object_store(url)


def execute_task(payload: Mapping[str, Any]) -> dict:
    """Run one stage task on a dask worker: read inputs, compute, write outputs.

    ``payload`` is plain data (stage name, parameters, input descriptors, object store URL);
    the return value is the output descriptors (digest, size, kind, media type, metadata).
    """
    started = utcnow()
    t0 = time.perf_counter()
    # Stages registered outside pdbv.workflows.stages (plugins, tests) register on import.
    importlib.import_module(payload["module"])
    definition = get_stage(payload["stage"])
    store = _store(payload["objects"])

    def load(item: Mapping) -> Any:
        try:
            data = store.get_bytes(item["digest"])  # verified against the digest
        except CatalogError as exc:
            raise type(exc)(f"input {item['name']}: {exc}") from None
        return codec(item["kind"]).decode(data)

    decoded = {
        name: [load(i) for i in item] if isinstance(item, list) else load(item)
        for name, item in payload["inputs"].items()
    }
    def field_of(key: str) -> dict:
        return {n: ([i[key] for i in v] if isinstance(v, list) else v[key]) for n, v in payload["inputs"].items()}

    ctx = StageContext(stage=payload["workflow_stage"], member=payload["member"],
                       input_metadata=field_of("metadata"), input_names=field_of("name"),
                       input_kinds=field_of("kind"), input_digests=field_of("digest"),
                       input_members=field_of("member"),
                       frames=tuple(payload["frames"]) if payload.get("frames") else None,
                       report_progress=_progress_reporter(payload.get("task")))
    params = definition.make_params(payload["params"])
    result = definition.func(**decoded, params=params, ctx=ctx)
    if not isinstance(result, Mapping) or set(result) != set(definition.outputs):
        raise WorkflowError(
            f"stage {definition.name!r} returned {sorted(result) if isinstance(result, Mapping) else type(result).__name__}, "
            f"expected outputs {sorted(definition.outputs)}"
        )
    outputs = {}
    for name, kind in definition.outputs.items():
        value, metadata, media_type = result[name], {}, None
        if isinstance(value, Output):
            value, metadata, media_type = value.value, dict(value.metadata), value.media_type
        c = codec(kind)
        digest, size = store.put_bytes(c.encode(value))
        outputs[name] = dict(kind=kind, digest=digest, size=size, media_type=media_type or c.media_type,
                             metadata=metadata)
    return dict(outputs=outputs, started=started, ended=utcnow(), seconds=time.perf_counter() - t0,
                worker=getattr(_current_worker(), "address", None))


def _current_worker():
    """The dask worker running this, or None off a worker."""
    try:
        from distributed import get_worker

        return get_worker()
    except (ImportError, ValueError):
        return None


PROGRESS_TOPIC = "pdbv-task-progress"


def _progress_reporter(task: str | None):
    """``report(done, total, unit)`` for a task on a dask worker: a dask event on
    :data:`PROGRESS_TOPIC` at most every half second (and always the last), or None off a
    worker."""
    worker = _current_worker()
    if task is None or worker is None:
        return None
    last = [-1.0]

    def report(done: int, total: int, unit: str) -> None:
        now = time.monotonic()
        if done < total and now - last[0] < 0.5:
            return
        last[0] = now
        worker.log_event(PROGRESS_TOPIC, {"task": task, "done": done, "total": total, "unit": unit})

    return report


# -- on the driver -------------------------------------------------------------------------

def local_client(workers: int | None = None):
    """A dask client on a new LocalCluster of ``workers`` single-threaded processes (default:
    one per core); ``client.cluster`` is the cluster to close after the client."""
    from distributed import Client, LocalCluster

    n = workers or os.cpu_count() or 1
    log.info("starting a local dask cluster: %d worker process(es)", n)
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.CRITICAL)
    return Client(cluster)


def batch_member(member: str, frames: tuple[int, int]) -> str:
    """The member name of a frame batch of ``member``: ``NAME+f00000-00030`` (a name, never
    parsed back: a slot keeps its base member and frame range)."""
    return f"{member}+f{frames[0]:05d}-{frames[1]:05d}"


def artifact_name(member: str | None, stage: str, output: str | None = None) -> str:
    """The name of a stage output's artifact: ``[MEMBER.]STAGE[.OUTPUT]`` (the output named
    only for stages with several); :func:`artifact_name_parts` is its inverse."""
    base = f"{stage}.{output}" if output else stage
    return f"{member}.{base}" if member else base


def artifact_name_parts(name: str, member: str | None) -> tuple[str | None, str, str | None]:
    """``(member, stage, output)`` of an artifact name made by :func:`artifact_name` (stage
    names have no '.'; the member, which may, is the artifact's own)."""
    rest = name[len(member) + 1:] if member and name.startswith(member + ".") else name
    stage, _, output = rest.partition(".")
    return (member if rest is not name else None), stage, (output or None)


def connect(scheduler: str | None = None, workers: int | None = None, worker_timeout: float = WORKER_TIMEOUT_S):
    """The one way to a dask client: on the existing cluster at ``scheduler`` (waiting up to
    ``worker_timeout`` s for a first worker if it has none), else on a new local cluster
    (:func:`local_client`). Close it with :func:`disconnect`."""
    if not scheduler:
        return local_client(workers)
    from distributed import Client

    log.info("connecting to dask scheduler %s", scheduler)
    client = Client(scheduler, timeout="20s")
    if not client.scheduler_info().get("workers"):
        log.warning("waiting up to %.0f s for a worker to join dask scheduler %s "
                    "(tasks cannot start before one does)", worker_timeout, scheduler)
        try:
            client.wait_for_workers(1, timeout=worker_timeout)
        except (TimeoutError, OSError):
            client.close()
            raise WorkflowError(
                f"dask scheduler {scheduler} has no workers: none joined within {worker_timeout:.0f} s (start "
                f"some with `dask worker {scheduler}`, or wait longer with --worker-timeout)") from None
    return client


def disconnect(client) -> None:
    """Close a client from :func:`connect`, and the local cluster it started, if any."""
    cluster = client.cluster  # None for a client of an existing scheduler
    client.close()
    if cluster is not None:
        cluster.close()


def _external(source: str) -> bool:
    return source == "files" or source.startswith("dataset:")


# Stage functions whose outputs are a dataset's sources in normalized form (what `pdbv
# ingest` makes, and the `pdbv` workflow's own normalization); every other stage's output is
# derived from them.
SOURCE_STAGES = ("normalize_source", "validate_capture_session", "validate_sensor_session")


def is_derived(art: Artifact) -> bool:
    """Whether a workflow stage derived this artifact (a captured, synthesized, tracked
    motion; features; a vocabulary) rather than normalizing a source. Source files and
    artifacts put through the API are sources."""
    if art.run_id is None or not art.producer or art.producer == "pdbv ingest":
        return False
    return art.producer.rsplit(":", 1)[-1] not in SOURCE_STAGES


def dataset_items(cat: Catalog, dataset: str, source: str) -> list[Item]:
    """Input items of a ``dataset:KIND[?name=GLOB]`` source, one per member.

    ``dataset:KIND`` takes the latest version of each of the dataset's *source* artifacts of
    that kind (ingested or put, see :func:`is_derived`): a motion a workflow derived (captured,
    synthesized, tracked) is never read as a source motion unless asked for with
    ``?name=GLOB``, which takes every artifact of the kind whose name matches.
    """
    kind, _, query = source[len("dataset:"):].partition("?")
    pattern = query[len("name="):] if query.startswith("name=") else None
    found = cat.ls(dataset, kind=kind)
    chosen = [a for a in found if (fnmatch.fnmatchcase(a.name, pattern) if pattern is not None else not is_derived(a))]
    if not chosen and pattern is None and found:
        names = ", ".join(a.name for a in found[:3]) + (", ..." if len(found) > 3 else "")
        raise WorkflowError(
            f"dataset {dataset!r} has no ingested {kind} artifacts, only {len(found)} that workflows derived "
            f"({names}): take them with dataset:{kind}?name=GLOB (for example "
            f"dataset:{kind}?name=*.{found[0].name.rsplit('.', 1)[-1]}), or ingest sources")
    items = [Item(a.member or a.name, a.kind, a.digest, a.size, a.name, a.metadata, artifact=a) for a in chosen]
    by_member: dict[str, list[str]] = {}
    for item in items:
        by_member.setdefault(item.member, []).append(item.name)
    clash = {m: names for m, names in by_member.items() if len(names) > 1}
    if clash:
        member, names = next(iter(sorted(clash.items())))
        raise WorkflowError(
            f"member {member!r} has {len(names)} {kind} artifacts in dataset {dataset!r} ({', '.join(names)}): "
            f"choose with dataset:{kind}?name=GLOB (for example dataset:{kind}?name=*.{names[0].rsplit('.', 1)[-1]})")
    return items


class Runner:
    """Plans and runs one workflow over one dataset. Use :func:`run_workflow`."""

    def __init__(self, cat: Catalog, wf: Workflow, dataset: str, *, files: Sequence[Item] = (),
                 client=None, scheduler: str | None = None, workers: int | None = None,
                 keep_going: bool = False, progress: Progress | None = None,
                 worker_timeout: float = WORKER_TIMEOUT_S):
        self.cat, self.wf, self.dataset = cat, wf, dataset
        self.files = list(files)
        self.client, self.scheduler, self.workers = client, scheduler, workers
        self.worker_timeout = worker_timeout
        self.keep_going = keep_going
        self.progress = progress or (lambda event, slot, result: None)
        self._own_client = False
        self._subscribed = False
        self.slots: dict[tuple, Slot] = {}
        self.external: dict[str, list[Item]] = {}
        self._plan()

    # planning

    def _source_items(self, source: str) -> list[Item]:
        if source not in self.external:
            if source == "files":
                items = self.files
            else:
                items = dataset_items(self.cat, self.dataset, source)
            self.external[source] = items
        return self.external[source]

    def _members_of(self, sname: str, input_name: str) -> list[tuple[str, str]]:
        """``(member, base)`` of each item of an input: a frame batch's base is its member."""
        source = self.wf.stages[sname].inputs[input_name]
        if source == "files" or source.startswith("dataset:"):
            return [(i.member, i.member) for i in self._source_items(source)]
        up = source.split(".")[0]
        return [(s.member, s.base or s.member) for s in self.slots.values() if s.stage == up]

    def _batched(self, stage: str) -> bool:
        return any(s.frames is not None for s in self.slots.values() if s.stage == stage)

    def _match(self, up: str, member: str | None, base: str | None) -> tuple:
        """The slot of stage ``up`` for a member: the same member, else its batch's member."""
        if (up, member) in self.slots:
            return (up, member)
        return (up, base)

    def _batches(self, sname: str, member: str) -> list[tuple[str, tuple[int, int]]]:
        spec = self.wf.stages[sname]
        source = spec.inputs[spec.for_each[0]]
        item = next(i for i in self._source_items(source) if i.member == member)
        frames = item.metadata.get("frames")
        if not isinstance(frames, int) or frames < 1:
            raise WorkflowError(f"{self.wf.where(sname)}frames_per_task: {item.name} records no frame count")
        n = spec.frames_per_task
        return [(batch_member(member, (a, min(a + n, frames))), (a, min(a + n, frames))) for a in range(0, frames, n)]

    def _plan(self) -> None:
        for sname in self.wf.order:
            spec = self.wf.stages[sname]
            if spec.for_each:
                member_sets = [self._members_of(sname, fe) for fe in spec.for_each]
                known = [{m for m, _ in ms} | {b for _, b in ms} for ms in member_sets[1:]]
                members = [m for m, b in member_sets[0] if all(m in k or b in k for k in known)]
                if len(set(members)) != len(members):
                    dupes = sorted({m for m in members if members.count(m) > 1})
                    raise WorkflowError(f"{self.wf.where(sname)}members {dupes} appear twice in {spec.for_each[0]!r}")
                if not members:
                    src = spec.inputs[spec.for_each[0]]
                    hint = " (ingest some with `pdbv ingest`)" if src.startswith("dataset:") else ""
                    raise WorkflowError(f"{self.wf.where(sname)}no items to run over: {src!r} is empty "
                                        f"in dataset {self.dataset!r}{hint}")
            else:
                members = [None]
            units = []  # (member, base, frames)
            for member in members:
                if spec.frames_per_task:
                    units.extend((name, member, frames) for name, frames in self._batches(sname, member))
                    continue
                base, frames = member, None
                for fe in spec.for_each:
                    source = spec.inputs[fe]
                    if not _external(source) and (source.split(".")[0], member) in self.slots:
                        up_slot = self.slots[(source.split(".")[0], member)]
                        base, frames = up_slot.base or member, up_slot.frames
                        break
                units.append((member, base, frames))
            for member, base, frames in units:
                deps = []
                for input_name, source in spec.inputs.items():
                    if _external(source):
                        continue
                    up = source.split(".")[0]
                    if input_name in spec.for_each:
                        deps.append(self._match(up, member, base))
                    elif member is not None and self._batched(up):  # a member's batches, gathered
                        deps.extend(s.id for s in self.slots.values() if s.stage == up and s.base == member)
                    else:
                        deps.extend(s.id for s in self.slots.values() if s.stage == up)
                self.slots[(sname, member)] = Slot(sname, member, deps, base=base, frames=frames)

    def _resolve_inputs(self, slot: Slot) -> dict:
        spec = self.wf.stages[slot.stage]
        out: dict[str, Any] = {}
        for input_name, source in spec.inputs.items():
            is_list, _ = spec.definition.input_kinds(input_name)
            if _external(source):
                items = self._source_items(source)
                if input_name in spec.for_each:
                    out[input_name] = next(i for i in items if i.member in (slot.member, slot.base))
                else:
                    out[input_name] = list(items)
                continue
            up, _, output = source.partition(".")
            output = output or next(iter(self.wf.stages[up].definition.outputs))
            if input_name in spec.for_each:
                out[input_name] = self.slots[self._match(up, slot.member, slot.base)].outputs[output]
            else:
                ups = [s for s in self.slots.values() if s.stage == up]
                if slot.member is not None and self._batched(up):
                    ups = sorted((s for s in ups if s.base == slot.member), key=lambda s: s.frames)
                items = [s.outputs[output] for s in ups]
                # spec is loaded with the workflow already; importing it with this module would load every stage
                from .spec import fans_out

                out[input_name] = items if is_list or fans_out(self.wf, slot.stage, input_name) else items[0]
        return out

    def _output_name(self, slot: Slot, output: str) -> str:
        spec = self.wf.stages[slot.stage]
        return artifact_name(slot.member, slot.stage, output if len(spec.definition.outputs) > 1 else None)

    def _params(self, slot: Slot) -> dict:
        spec = self.wf.stages[slot.stage]
        params = spec.definition.make_params(spec.params)
        return asdict(params) if params is not None else {}

    def _task_key(self, slot: Slot) -> str:
        spec = self.wf.stages[slot.stage]
        inputs = {n: ([i.digest for i in v] if isinstance(v, list) else v.digest) for n, v in slot.inputs.items()}
        names = {o: self._output_name(slot, o) for o in spec.definition.outputs}
        return sha256_bytes(canonical_json(dict(
            stage=spec.stage, code=spec.definition.code_version, params=self._params(slot),
            inputs=inputs, dataset=self.dataset, outputs=names)).encode())

    def _ready(self, slot: Slot) -> bool:
        return slot.status == "waiting" and all(
            self.slots[d].status in ("done", "cached") for d in slot.deps)

    def _blocked(self, slot: Slot) -> bool:
        return any(self.slots[d].status in ("failed", "skipped") for d in slot.deps)

    def _pending_specs(self, slot: Slot) -> list[ArtifactSpec]:
        specs = []
        for value in slot.inputs.values():
            for item in value if isinstance(value, list) else [value]:
                if item.pending is not None and item.artifact is None:
                    specs.append(item.pending)
        return specs

    def _lookup_cache(self, slot: Slot) -> bool:
        found = self.cat.task_outputs(slot.key)
        if not found or not all(self.cat.objects.exists(a.digest) for a in found.values()):
            return False
        names = {o: self._output_name(slot, o) for o in self.wf.stages[slot.stage].definition.outputs}
        if set(found) != set(names) or any(found[o].name != names[o] for o in names):
            return False
        slot.outputs = {o: Item(a.member, a.kind, a.digest, a.size, a.name, a.metadata, artifact=a)
                        for o, a in found.items()}
        return True

    # running

    def _ensure_client(self):
        if self.client is None:
            self.client = connect(self.scheduler, self.workers, self.worker_timeout)
            self._own_client = True
        if not self._subscribed:
            self.client.subscribe_topic(PROGRESS_TOPIC, self._on_task_progress)
            self._subscribed = True
        return self.client

    def _on_task_progress(self, event) -> None:
        """A running task's ``ctx.progress`` report (on the client's event-loop thread)."""
        _, msg = event
        if not isinstance(msg, dict):
            return
        # Keys are known once a slot's inputs are (at submission), so look among the running.
        slot = next((s for s in self.slots.values() if s.status == "running" and s.key == msg.get("task")), None)
        if slot is not None:
            self.progress("progress", slot, msg)

    def close(self) -> None:
        if self._subscribed and self.client is not None:
            self.client.unsubscribe_topic(PROGRESS_TOPIC)
            self._subscribed = False
        if self._own_client and self.client is not None:
            disconnect(self.client)
            self.client = None

    def _payload(self, slot: Slot) -> dict:
        spec = self.wf.stages[slot.stage]
        return dict(
            stage=spec.stage, module=spec.definition.func.__module__, workflow_stage=slot.stage,
            member=slot.member, params=self._params(slot), objects=self.cat.objects_url, frames=slot.frames,
            task=slot.key,
            inputs={n: ([i.payload() for i in v] if isinstance(v, list) else v.payload())
                    for n, v in slot.inputs.items()},
        )

    def _commit(self, run_id: int, slot: Slot, result: Mapping) -> None:
        spec = self.wf.stages[slot.stage]
        pending = self._pending_specs(slot)
        specs: list[ArtifactSpec] = list(pending)
        parents = []
        for name, value in slot.inputs.items():
            for item in value if isinstance(value, list) else [value]:
                parents.append((item.artifact.id if item.artifact else item.pending.key, name))
        index = {}
        for output, desc in result["outputs"].items():
            index[output] = len(specs)
            specs.append(ArtifactSpec(
                dataset=self.dataset, name=self._output_name(slot, output), kind=desc["kind"],
                digest=desc["digest"], size=desc["size"], media_type=desc["media_type"],
                member=slot.member, parameters=self._params(slot), metadata=desc["metadata"],
                producer=f"{self.wf.name}.{slot.stage}:{spec.stage}", code_version=spec.definition.code_version,
                parents=parents,
            ))
        task = dict(stage=slot.stage, member=slot.member, task_key=slot.key, status="done",
                    started=result["started"], ended=result["ended"], seconds=result["seconds"],
                    parameters=self._params(slot), worker=result.get("worker"))
        arts = self.cat.commit(specs, run_id=run_id, task=task, task_outputs=index)
        slot.new = any(a.new for a in arts[len(pending):]) or any(a.new for a in arts[:len(pending)])
        self._adopt_pending(pending, arts)
        slot.outputs = {o: Item(arts[i].member, arts[i].kind, arts[i].digest, arts[i].size, arts[i].name,
                                arts[i].metadata, artifact=arts[i]) for o, i in index.items()}

    def _adopt_pending(self, pending: list[ArtifactSpec], arts: list[Artifact]) -> None:
        by_key = {spec.key: art for spec, art in zip(pending, arts, strict=False)}
        for items in self.external.values():
            for item in items:
                if item.pending is not None and item.pending.key in by_key:
                    item.artifact = by_key[item.pending.key]

    def _fail(self, run_id: int, slot: Slot, exc: BaseException, result: RunResult) -> None:
        """Mark a task failed with its error (and traceback), and record it in the run."""
        slot.status = "failed"
        slot.error = _excerpt(f"{type(exc).__name__}: {exc}")
        slot.traceback = "".join(traceback.format_exception(exc))
        self.cat.record_task(run_id, dict(stage=slot.stage, member=slot.member, task_key=slot.key, status="failed",
                                          error=slot.error, ended=utcnow(), parameters=self._params(slot)))
        self.progress("failed", slot, result)

    def dry_run(self) -> RunResult:
        """Resolve what can be resolved without running anything."""
        for sname in self.wf.order:
            for slot in [s for s in self.slots.values() if s.stage == sname]:
                if any(self.slots[d].status == "would-run" for d in slot.deps):
                    slot.status = "would-run"
                    continue
                slot.inputs = self._resolve_inputs(slot)
                slot.key = self._task_key(slot)
                slot.status = "cached" if self._lookup_cache(slot) else "would-run"
        return RunResult(None, self.wf.name, self.dataset, "dry-run", list(self.slots.values()), dry_run=True)

    def run(self, run_parameters: Mapping | None = None) -> RunResult:
        """Run the plan: slots whose inputs are ready are taken from the cache or submitted,
        finished tasks are committed as they complete, until nothing is left to start."""
        t_start = time.perf_counter()
        run_id = self.cat.start_run(self.wf.name, self.dataset, dict(run_parameters or {}),
                                    scheduler=self.scheduler or ("client" if self.client else "local"))
        result = RunResult(run_id, self.wf.name, self.dataset, "running", list(self.slots.values()))
        heartbeat = _Heartbeat(self.cat.root, run_id)
        running = _Running()
        failures: list[Slot] = []
        try:
            while True:
                if self._start_ready(run_id, result, running, failures):
                    continue
                if not running.futures:
                    break
                slot, outcome, error = running.next()
                if error is None:
                    error = self._commit_outcome(run_id, slot, outcome)
                if error is not None:
                    self._fail(run_id, slot, error, result)
                    failures.append(slot)
                    continue
                slot.status = "done"
                slot.seconds = outcome["seconds"]
                self.progress("done", slot, result)
            for slot in self.slots.values():
                if slot.status == "waiting":
                    slot.status = "skipped"
            status = "failed" if failures else "succeeded"
            error = "; ".join(f"{s.label}: {s.error}" for s in failures[:5]) or None
            self.cat.finish_run(run_id, status, error)
            result.status = status
            result.seconds = time.perf_counter() - t_start
        except BaseException as exc:
            running.cancel()
            self.cat.finish_run(run_id, "failed", _excerpt(f"{type(exc).__name__}: {exc}"))
            raise
        finally:
            heartbeat.stop()
        if failures and not self.keep_going:
            first = failures[0]
            raise RunFailed(f"stage {first.stage!r}" + (f" (member {first.member})" if first.member else "")
                            + f" failed: {first.error}", run_id=run_id, failures=failures)
        return result

    def _start_ready(self, run_id: int, result: RunResult, running: _Running, failures: list[Slot]) -> bool:
        """Skip slots whose inputs failed, and take from the cache or submit those whose
        inputs are ready; whether any slot changed."""
        progressed = False
        for slot in self.slots.values():
            if slot.status != "waiting":
                continue
            if self._blocked(slot):
                slot.status = "skipped"
                self.progress("skipped", slot, result)
                progressed = True
                continue
            if (failures and not self.keep_going) or not self._ready(slot):
                continue
            progressed = True
            slot.inputs = self._resolve_inputs(slot)
            slot.key = self._task_key(slot)
            if self._lookup_cache(slot):
                self._record_cached(run_id, slot)
                self.progress("cached", slot, result)
                continue
            spec = self.wf.stages[slot.stage]
            running.submit(self._ensure_client(), slot, self._payload(slot), spec.retries,
                           f"{slot.stage}-{slot.member or '_'}-{slot.key[:16]}-r{run_id}")
            slot.status = "running"
            self.progress("started", slot, result)
        return progressed

    def _record_cached(self, run_id: int, slot: Slot) -> None:
        pending = self._pending_specs(slot)
        if pending:
            self._adopt_pending(pending, self.cat.commit(pending, run_id=run_id))
        slot.status = "cached"
        now = utcnow()
        self.cat.record_task(run_id, dict(stage=slot.stage, member=slot.member, task_key=slot.key, status="cached",
                                          cache_hit=True, started=now, ended=now, seconds=0.0,
                                          parameters=self._params(slot)),
                             current=[item.artifact.id for item in slot.outputs.values() if item.artifact is not None])

    def _commit_outcome(self, run_id: int, slot: Slot, outcome: dict) -> Exception | None:
        """Commit a finished task's outputs; the error if that failed (the task fails, not the run)."""
        try:
            self._commit(run_id, slot, outcome)
        except CatalogError as exc:  # e.g. metadata that is not JSON
            self.cat.discard_unreferenced(d["digest"] for d in outcome["outputs"].values())
            return exc
        return None


class _Running:
    """The tasks submitted and not yet collected, in completion order."""

    def __init__(self):
        self.futures: dict[Any, Slot] = {}
        self._queue = None

    def submit(self, client, slot: Slot, payload: dict, retries: int, key: str) -> None:
        from distributed import as_completed

        fut = client.submit(execute_task, payload, pure=False, retries=retries, key=key)
        self.futures[fut] = slot
        if self._queue is None:
            self._queue = as_completed([fut], with_results=False)
        else:
            self._queue.add(fut)

    def next(self) -> tuple[Slot, dict | None, Exception | None]:
        """The next task to finish: its slot, and its outcome or the error it raised on its worker."""
        fut = next(self._queue)
        slot = self.futures.pop(fut)
        try:
            return slot, fut.result(), None
        except Exception as exc:  # the stage's own error, re-raised from the worker
            return slot, None, exc

    def cancel(self) -> None:
        for fut in self.futures:
            fut.cancel()


MAX_ERROR_CHARS = 1000


def _excerpt(text: str, limit: int = MAX_ERROR_CHARS) -> str:
    """An error as stored in a run record and printed: at most ``limit`` characters."""
    return text if len(text) <= limit else text[:limit] + f"... ({len(text) - limit} more characters)"


class _Heartbeat:
    """Marks a run alive every HEARTBEAT_S seconds from a thread with its own connection, so
    a driver killed outright shows as abandoned (see ``Catalog.runs``)."""

    def __init__(self, root, run_id: int):
        import threading

        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, args=(root, run_id), daemon=True,
                                        name=f"pdbv-heartbeat-{run_id}")
        self._thread.start()

    def _beat(self, root, run_id: int) -> None:
        cat = None
        try:
            cat = Catalog(root, create=False)
            while not self._stop.wait(HEARTBEAT_S):
                cat.heartbeat(run_id)
        except Exception as exc:  # a heartbeat must never take the run down
            log.warning("run %s heartbeat stopped: %s", run_id, exc)
        finally:
            if cat is not None:
                cat.close()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def run_workflow(cat: Catalog, wf: Workflow, dataset: str, *, files: Sequence[Item] = (), client=None,
                 scheduler: str | None = None, workers: int | None = None, dry_run: bool = False,
                 keep_going: bool = False, progress: Progress | None = None,
                 run_parameters: Mapping | None = None, worker_timeout: float = WORKER_TIMEOUT_S) -> RunResult:
    """Run (or plan, with ``dry_run``) workflow ``wf`` over ``dataset``.

    Parameters
    ----------
    cat : Catalog
    wf : Workflow
        From :func:`workflows.spec.load_workflow`.
    dataset : str
    files : sequence of Item
        Items for ``files`` inputs (source files for ingest).
    client : distributed.Client, optional
        Run on this client; otherwise ``scheduler`` (an address) or a new LocalCluster with
        ``workers`` processes (default: one per core), started only if a task must run.
    dry_run : bool
        Plan only: which tasks are cached, which would run.
    keep_going : bool
        Run every slot that does not depend on a failed one; report failures in the result
        instead of raising :class:`RunFailed`.
    progress : callable, optional
        Called as ``progress(event, slot, result)`` with events ``started``, ``done``,
        ``cached``, ``failed``, ``skipped``, and ``progress`` while a task that reports it
        (``ctx.progress``) runs, with ``result`` ``{"done", "total", "unit"}`` (from the
        client's event-loop thread).
    worker_timeout : float
        Seconds to wait for a worker on an existing scheduler with none before giving up
        (:class:`WorkflowError`).
    """
    runner = Runner(cat, wf, dataset, files=files, client=client, scheduler=scheduler, workers=workers,
                    keep_going=keep_going, progress=progress, worker_timeout=worker_timeout)
    try:
        return runner.dry_run() if dry_run else runner.run(run_parameters)
    finally:
        runner.close()
