"""``--backend ray``: a study's runs on a Ray cluster whose nodes share nothing but Ray.

No shared filesystem is assumed. A run trains in a node-private scratch directory
(``$UAVLDS_SCRATCH``, default ``$TMPDIR/uavlds-scratch``) and its files travel through Ray's
object store: after every checkpoint the worker sends the files that changed since the last
send (the checkpoint, the new replay-buffer chunk, CSVs, TensorBoard events), and the finished
run sends its result with the rest. The driver writes each file atomically into the run's
directory under ``--out`` (``checkpoint.pt`` last of the checkpoint's files, ``result.json``
last of all), so the driver's disk always holds a complete checkpoint, and the report, the
progress bar and a re-run read only the driver's disk.

Each attempt of a run is one streaming-generator task (:func:`attempt`). Ray's own retries
are off: when a worker or its node dies the driver submits the run again, with the files
the driver holds (its last complete checkpoint), to whichever node is free; that node
resumes from that checkpoint. Every attempt gets the study's code (``py_modules``: the
``uavlds`` package as the driver has it) and checks, before anything else, that its node
runs that code and the driver's versions of the pinned packages; a node that cannot
(another torch, no ray) refuses, is named, and gets no more runs of the study. A node that
cannot even import the package (no numpy or pyyaml) fails the attempt instead; that counts
as a retry, and the error names the worker's address.

Messages from :func:`attempt` to the driver (dicts, ``kind``):

- ``refused``: the node's ``why`` (code or packages differ); the run goes elsewhere;
- ``start``: the attempt's record (node, host, pid, the step it resumed from);
- ``files``: ``files`` (relative path -> bytes) changed since the last message, ``present``
  (every file of the run directory now: the driver deletes the others, e.g. old chunks);
- ``log``: ``lines``, the worker's warnings and errors (Python logging and ``warnings``);
- ``done``: ``result`` and the last ``files``/``present``;
- ``error``: ``error`` (one line) and ``traceback``: the run failed (not retried).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import os
import queue
import re
import shutil
import socket
import sys
import tempfile
import threading
import traceback
from collections import deque
from collections.abc import Callable, Iterator
from importlib import metadata
from pathlib import Path
from typing import Any

from uavlds.learn.backends import RESULT_NAME, Job, Outcome, _one_line, read_result, source_hash, train_job

SCRATCH_ENV = "UAVLDS_SCRATCH"
SHIP_LIMIT_MB = 2048
"""Largest message of one run's files (MiB); a bigger one fails the run naming the files."""
PINNED_EXTRAS = ("", "learn", "cluster")
"""The pyproject dependency groups a training node needs (core, ``learn``, ``cluster``)."""
_SKIP = (".lock",)
_LAST = {"checkpoint.pt": 1, RESULT_NAME: 2}
"""Write order on the driver: everything else, then the checkpoint, then the result."""


class ShipError(Exception):
    """A run's files could not travel (too large for one message)."""


# ----------------------------------------------------------------------------- files


Manifest = dict[str, tuple[int, int]]
"""Relative path -> (size, mtime_ns) of a run directory's files."""


def manifest(run_dir: Path) -> Manifest:
    """The run directory's files (no lock, no half-written ``*.tmp``)."""
    out: Manifest = {}
    for path in run_dir.rglob("*"):
        if path.is_file() and path.name not in _SKIP and not path.name.endswith(".tmp"):
            st = path.stat()
            out[path.relative_to(run_dir).as_posix()] = (st.st_size, st.st_mtime_ns)
    return out


def changed_files(run_dir: Path, since: Manifest, limit_mb: float) -> tuple[dict[str, bytes], Manifest]:
    """The files of ``run_dir`` new or changed since ``since``, and the manifest now.
    Raises :class:`ShipError` when they exceed ``limit_mb``."""
    now = manifest(run_dir)
    names = [n for n, stat in now.items() if since.get(n) != stat]
    size = sum(now[n][0] for n in names)
    if size > limit_mb * 2**20:
        biggest = sorted(names, key=lambda n: -now[n][0])[:3]
        listed = ", ".join(f"{n} {now[n][0] / 2**20:.0f} MiB" for n in biggest)
        raise ShipError(
            f"{size / 2**20:.0f} MiB of run files to send at once, over the {limit_mb:.0f} MiB limit "
            f"({listed}); a smaller train.buffer_size or a shorter train.checkpoint_every sends less"
        )
    return {n: (run_dir / n).read_bytes() for n in names}, now


def write_files(run_dir: Path, files: dict[str, bytes], present: list[str] | None = None) -> None:
    """Write ``files`` into ``run_dir``, each atomically (temporary name, fsync, rename), the
    checkpoint and the result last; then delete the files not in ``present`` (when given)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    for name in sorted(files, key=lambda n: (_LAST.get(n, 0), n)):
        path = run_dir / name
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            f.write(files[name])
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    if present is not None:
        for name in set(manifest(run_dir)) - set(present):
            (run_dir / name).unlink()


def scratch_dir(job: Job) -> Path:
    """The node-private directory the job trains in (unique per study and run)."""
    root = Path(os.environ.get(SCRATCH_ENV) or Path(tempfile.gettempdir()) / "uavlds-scratch")
    return root / f"{job.name}-{hashlib.sha256(job.run_dir.encode()).hexdigest()[:10]}"


# ----------------------------------------------------------------------------- the node's side


def pinned_packages() -> dict[str, str]:
    """Installed versions of the packages a training node needs (pyproject's core, ``learn``
    and ``cluster`` requirements), by the driver's installed ``uavlds`` metadata."""
    names = []
    for req in metadata.requires("uavlds") or []:
        spec, _, marker = req.partition(";")
        extra = marker.split("==")[-1].strip().strip("\"'") if "extra" in marker else ""
        if extra in PINNED_EXTRAS:
            names.append(spec.split("==")[0].split("[")[0].strip())
    return {"python": sys.version.split()[0], **{n: _installed(n) for n in dict.fromkeys(names)}}


def _installed(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "missing"


def node_problem(code_hash: str, packages: dict[str, str]) -> str | None:
    """Why this node cannot run the study's jobs (other code or package versions), or None."""
    if source_hash() != code_hash:
        import uavlds

        return (
            f"its uavlds ({Path(uavlds.__file__).parent}) has source hash {source_hash()}, "
            f"the study's is {code_hash}"
        )
    here = {"python": sys.version.split()[0], **{n: _installed(n) for n in packages if n != "python"}}
    differ = [f"{n} {here[n]} (driver {want})" for n, want in packages.items() if here[n] != want]
    return f"other packages than the driver's: {', '.join(differ)}" if differ else None


def _where() -> dict[str, str]:
    import ray

    node = ray.get_runtime_context().get_node_id()
    return {"node": node, "ip": ray.util.get_node_ip_address(), "host": socket.gethostname()}


class _Forward(logging.Handler):
    """Sends the worker's warnings and errors to the driver as ``log`` messages."""

    def __init__(self, messages: queue.Queue) -> None:
        super().__init__(logging.WARNING)
        self.messages = messages
        self.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.put({"kind": "log", "lines": self.format(record).splitlines()})


def attempt(
    job: Job, seed_files: dict[str, bytes], packages: dict[str, str], limit_mb: float
) -> Iterator[dict[str, Any]]:
    """One attempt of ``job`` on this node (a Ray streaming-generator task): check the node,
    unpack the driver's files of the run into scratch, train (in a thread, so that this
    generator can send the files of each checkpoint as it completes) and evaluate, yielding
    the messages of the module docstring. The scratch directory is removed at the end."""
    where = _where()
    why = node_problem(job.code.get("hash", ""), packages)
    if why:
        yield {"kind": "refused", **where, "why": why}
        return
    run_dir = scratch_dir(job)
    shutil.rmtree(run_dir, ignore_errors=True)  # a dead attempt's leftovers: the driver's copy rules
    write_files(run_dir, seed_files)
    messages: queue.Queue = queue.Queue()
    sent = manifest(run_dir)
    outcome: dict[str, Any] = {}

    def send_files(step: int) -> None:
        nonlocal sent
        files, sent = changed_files(run_dir, sent, limit_mb)
        messages.put({"kind": "files", "step": step, "files": files, "present": list(sent)})

    def train() -> None:
        try:
            start = lambda record: messages.put({"kind": "start", **record})  # noqa: E731
            outcome["result"] = train_job(job, run_dir, {**where, "dir": str(run_dir)}, start, send_files)
            outcome["files"], outcome["present"] = changed_files(run_dir, sent, limit_mb)
        except BaseException as exc:  # reported to the driver, which decides
            outcome["error"] = _one_line(exc)
            outcome["traceback"] = traceback.format_exc()
        finally:
            messages.put(None)

    forward = _Forward(messages)
    root = logging.getLogger()
    root.addHandler(forward)
    logging.captureWarnings(True)
    try:
        worker = threading.Thread(target=train, name=f"train-{job.name}", daemon=True)
        worker.start()
        while (message := messages.get()) is not None:
            yield message
        worker.join()
        # the files are in ``outcome``: remove scratch before the last message, after which the
        # driver may be gone (and this generator never resumed to its finally)
        shutil.rmtree(run_dir, ignore_errors=True)
        if "error" in outcome:
            yield {"kind": "error", **where, "error": outcome["error"], "traceback": outcome["traceback"]}
        else:
            yield {
                "kind": "done",
                **where,
                "result": outcome["result"],
                "files": outcome["files"],
                "present": list(outcome["present"]),
            }
    finally:
        root.removeHandler(forward)
        shutil.rmtree(run_dir, ignore_errors=True)


# ----------------------------------------------------------------------------- the driver's side


def code_env() -> dict[str, Any]:
    """The job's runtime environment: this process's ``uavlds`` package as ``py_modules``
    (uploaded once by ``ray.init``, unpacked on every node in front of whatever it has)."""
    import uavlds

    return {"py_modules": [str(Path(uavlds.__file__).resolve().parent)], "excludes": ["__pycache__"]}


class _Brief(io.TextIOBase):
    """``sys.stdout`` of the driver while the runs go: Ray prints what its nodes report to
    the driver (a dead node's raylet comes with a 20-line log excerpt); of each such message
    the first line goes on, shortened, its indented rest not. Other lines pass unchanged."""

    def __init__(self, out) -> None:
        self.out, self.pending, self.inside, self.lock = out, "", False, threading.Lock()

    def write(self, text: str) -> int:
        with self.lock:
            *lines, self.pending = (self.pending + text).split("\n")
            for line in lines:
                plain = re.sub(r"\x1b\[[0-9;]*m", "", line)
                if plain.startswith("(raylet)"):
                    self.inside = True
                    self.out.write(f"Ray: {plain.removeprefix('(raylet)').strip()[:160]}\n")
                elif not (self.inside and (not plain.strip() or plain[0] in " \t")):
                    self.inside = False
                    self.out.write(line + "\n")
        return len(text)

    def flush(self) -> None:
        self.out.flush()


def _short(node: str) -> str:
    return node[:8]


def task_resources(job: Job) -> dict[str, int]:
    """What one run reserves on its node: ``--threads`` CPUs, and a GPU when it trains on CUDA
    (``auto`` reserves none: it takes a GPU only where its node happens to have a free one)."""
    return {"num_cpus": job.threads, "num_gpus": 1 if job.device.startswith("cuda") else 0}


class RayBackend:
    """Runs jobs on the Ray cluster at ``address`` (``HOST:PORT`` of its head; None: a Ray
    instance on this machine), at most ``workers`` at a time (None: the cluster's CPUs over
    each run's threads). Each run reserves ``job.threads`` CPUs. A run whose worker or node
    died is submitted again, up to ``max_retries`` times, from the driver's last checkpoint.
    The code travels with ``ray.init`` (:func:`code_env`); in a process where Ray is running
    already, its own runtime environment applies (and the nodes' check still guards it)."""

    def __init__(
        self,
        address: str | None = None,
        workers: int | None = None,
        max_retries: int = 3,
        limit_mb: float = SHIP_LIMIT_MB,
    ) -> None:
        self.address, self.workers, self.max_retries, self.limit_mb = address, workers, max_retries, limit_mb

    def run(
        self, jobs: list[Job], tick: Callable[[], None], note: Callable[[str], None] = print
    ) -> Iterator[Outcome]:
        try:
            import ray
        except ModuleNotFoundError:
            from uavlds.cli import UserError

            raise UserError("--backend ray needs Ray: pip install '.[cluster]'") from None
        started = not ray.is_initialized()
        if started:
            self._connect(ray)
        with contextlib.redirect_stdout(_Brief(sys.stdout)):  # until Ray stops printing
            try:
                yield from self._run(ray, jobs, tick, note)
            finally:
                if started:
                    ray.shutdown()

    def _connect(self, ray) -> None:
        from uavlds.cli import UserError

        host, _, port = (self.address or "").rpartition(":")
        if port.isdigit():  # Ray itself would retry a dead address for minutes
            try:
                socket.create_connection((host, int(port)), timeout=5).close()
            except OSError as exc:
                raise UserError(
                    f"--address {self.address}: no Ray head answers there ({exc.strerror or exc}); "
                    "start one with ray start --head --port=PORT"
                ) from None

        where = (
            {"address": self.address}
            if self.address
            else {"num_cpus": self.workers, "include_dashboard": False}
        )
        try:
            # Workers' output is forwarded by attempt() as messages, not Ray's log stream (it
            # would land in the middle of the progress bar); Ray's own logging: errors only.
            ray.init(log_to_driver=False, logging_level=logging.ERROR, runtime_env=code_env(), **where)
        except Exception as exc:  # no cluster there, a wrong or missing token, another Ray version
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise UserError(
                f"--address {self.address or '(local)'}: cannot start or join Ray: {first} "
                "(a cluster with token authentication needs its token here too: docs/baselines.md, 'Ray cluster')"
            ) from None

    def _run(
        self, ray, jobs: list[Job], tick: Callable[[], None], note: Callable[[str], None]
    ) -> Iterator[Outcome]:
        from uavlds.cli import UserError

        nodes = [n for n in ray.nodes() if n["Alive"]]
        cpus = int(ray.cluster_resources().get("CPU", 0))
        threads = max(j.threads for j in jobs)
        biggest = max(int(n["Resources"].get("CPU", 0)) for n in nodes)
        if threads > biggest:
            raise UserError(
                f"--threads {threads}: no node of the cluster has that many CPUs (at most {biggest})"
            )
        limit = self.workers or max(1, cpus // threads)
        note(f"Ray: {len(nodes)} nodes, {cpus} CPUs; up to {limit} runs at a time, {threads} CPUs each")
        task = ray.remote(attempt)
        every = {
            "max_retries": 0,  # the driver retries, from the checkpoint it holds (see the module doc)
            "num_returns": "streaming",
        }
        packages = pinned_packages()
        queue_, running = deque(jobs), {}
        tries = {j.run_dir: 0 for j in jobs}
        refused: dict[str, str] = {}  # node -> why
        try:
            while queue_ or running:
                while queue_ and len(running) < limit:
                    job = queue_.popleft()
                    try:
                        seed = _driver_files(job, self.limit_mb)
                    except ShipError as exc:
                        yield job, None, f"its checkpoint cannot travel: {exc}"
                        continue
                    options: dict[str, Any] = {**every, **task_resources(job)}
                    if refused:
                        options["label_selector"] = {"ray.io/node-id": f"!in({','.join(refused)})"}
                    running[task.options(**options).remote(job, seed, packages, self.limit_mb)] = [job, None]
                ready, _ = ray.wait(list(running), num_returns=1, timeout=1.0)
                tick()
                for gen in ready:
                    job, node = running[gen]
                    try:
                        message = ray.get(next(gen))
                    except StopIteration:
                        del running[gen]
                        yield job, None, "its task ended without a result"
                        continue
                    except ray.exceptions.RayError as exc:  # the worker, its node or its runtime env died
                        del running[gen]
                        tries[job.run_dir] += 1
                        why = _ray_error(exc, ray)
                        where = f" on node {_short(node)}" if node else ""
                        if tries[job.run_dir] > self.max_retries:
                            yield job, None, f"{why}{where}; {self.max_retries} retries used up"
                        else:
                            note(f"{job.name}: {why}{where}; retrying from the driver's checkpoint")
                            queue_.appendleft(job)
                        continue
                    kind = message["kind"]
                    if kind == "start":
                        running[gen][1] = message["node"]
                        note(
                            f"{job.name}: node {_short(message['node'])} ({message['ip']}, {message['host']}), "
                            f"from step {message['start_step']}"
                        )
                    elif kind == "files":
                        write_files(Path(job.run_dir), message["files"], message["present"])
                    elif kind == "log":
                        for line in message["lines"]:
                            note(f"{job.name} [{_short(node or '?')}]: {line}")
                    elif kind == "refused":
                        del running[gen]
                        refused[message["node"]] = message["why"]
                        note(
                            f"node {_short(message['node'])} ({message['ip']}) refused {job.name}: {message['why']}"
                        )
                        alive = {n["NodeID"] for n in ray.nodes() if n["Alive"]}
                        if alive <= set(refused):
                            reasons = "; ".join(f"{_short(n)}: {w}" for n, w in refused.items())
                            for j in [job, *queue_]:
                                yield j, None, f"no node of the cluster can run it ({reasons})"
                            queue_.clear()
                        else:
                            queue_.appendleft(job)
                    elif kind == "error":
                        del running[gen]
                        for line in message["traceback"].rstrip().splitlines():
                            note(f"{job.name} [{_short(message['node'])}]: {line}")
                        yield job, None, f"{message['error']} (on node {_short(message['node'])})"
                    elif kind == "done":
                        del running[gen]
                        write_files(Path(job.run_dir), message["files"], message["present"])
                        if read_result(job) is None:
                            yield job, None, f"its result did not arrive in {job.run_dir}"
                        else:
                            yield job, message["result"], None
        finally:
            for gen in running:  # Ctrl-C or an error of the driver: stop the runs (they resume next time)
                ray.cancel(gen, force=True)


def _driver_files(job: Job, limit_mb: float) -> dict[str, bytes]:
    """Every file the driver holds of the job's run (none for a new run): what the attempt starts from."""
    run_dir = Path(job.run_dir)
    return changed_files(run_dir, {}, limit_mb)[0] if run_dir.is_dir() else {}


def _ray_error(exc: BaseException, ray) -> str:
    """One line for a Ray failure: what died (or the task's own exception), without Ray's paragraphs."""
    if isinstance(exc, ray.exceptions.RayTaskError) and exc.cause:  # e.g. the node cannot import uavlds
        return f"{_one_line(exc.cause)[:200]} (worker at {exc.ip})"
    known = {
        ray.exceptions.NodeDiedError: "its node died",
        ray.exceptions.WorkerCrashedError: "its worker process died",
        ray.exceptions.ObjectLostError: "a message from it was lost with its node",
    }
    said = next((what for kind, what in known.items() if isinstance(exc, kind)), None)
    return said or f"{type(exc).__name__}: {(str(exc).strip().splitlines() or [''])[0][:200]}"
