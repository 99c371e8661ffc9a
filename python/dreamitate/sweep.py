"""Run a ``dreamitate experiment`` as a sweep on Ray.

``dreamitate experiment ... --list-jobs`` prints the experiment as independent, deterministic
jobs (JSON lines): one builds the artefacts every run shares, one per detector seed builds that
detector, one per (method, detector seed, learning seed) learns and evaluates, and the last
line is the merge, which writes the report. Every job writes its own folder under the
experiment's ``--out``, which all machines must share (a network file system or a volume
mounted on every node), and starts only once the jobs it ``needs`` finished.

:func:`run_sweep` runs that list on a Ray cluster: each job becomes a Ray task asking for the
job's ``cpus`` (capped at the largest node's cores, so that a job a small cluster cannot fit
still runs), submitted once the jobs it needs succeeded; a job that dies (killed by a signal,
its worker or node lost) or fails is retried once; a job whose needed job failed for good is
not started and reported with the reason. The merge runs last (as a Ray task too, so that it
runs where the shared folder is) once every artefact job succeeded; a lost learning run then
shows in the report as a run that did not finish. The figures are those of a one-machine
``dreamitate experiment`` with the same arguments (docs/sweep.md).

Example::

    import ray
    from dreamitate.sweep import run_sweep

    ray.init()  # or ray.init(address="auto") on a cluster
    result = run_sweep(["--task", "block-on-block", "--seeds", "5",
                        "--out", "/shared/exp-bob"])
    print(result.report, [j.id for j in result.failed])

Ray is an optional dependency (``pip install ray``); this module imports it only when a sweep
runs, so that listing jobs works without it.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

__all__ = [
    "Job",
    "JobResult",
    "SweepResult",
    "find_binary",
    "list_jobs",
    "run_jobs",
    "run_sweep",
]

#: How many times a job runs at most: once, and once more if it died or failed.
ATTEMPTS = 2
#: Characters of a job's output kept in its :class:`JobResult`.
TAIL_CHARS = 4000


@dataclass(frozen=True)
class Job:
    """One job of an experiment, as ``--list-jobs`` prints it.

    ``phase`` 0 builds the shared artefacts, 1 the detectors, 2 the learning runs, 3 is the
    merge; a job ``needs`` only jobs of earlier phases. ``command`` is the full command line
    (the binary first), ``out`` the folder the job writes, ``cpus`` the cores it asks for.
    ``info`` keeps the line's other fields (the run's method and seeds, a detector's seed).
    """

    id: str
    phase: int
    kind: str
    needs: Tuple[str, ...]
    cpus: int
    out: str
    command: Tuple[str, ...]
    info: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_json(cls, line: str) -> "Job":
        """A job from one line of ``--list-jobs``."""
        d = json.loads(line)
        known = {"id", "phase", "kind", "needs", "cpus", "out", "command"}
        try:
            return cls(
                id=str(d["id"]),
                phase=int(d["phase"]),
                kind=str(d["kind"]),
                needs=tuple(str(n) for n in d["needs"]),
                cpus=int(d["cpus"]),
                out=str(d["out"]),
                command=tuple(str(a) for a in d["command"]),
                info={k: v for k, v in d.items() if k not in known},
            )
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"not a job line of --list-jobs: {line!r} ({e})") from None

    def with_binary(self, binary: str) -> "Job":
        """The same job run by ``binary`` (the path of ``dreamitate`` on the workers)."""
        return replace(self, command=(binary,) + self.command[1:])


@dataclass
class JobResult:
    """What became of one job: ``ok`` once it exited with status 0; ``attempts`` it took;
    ``returncode`` of its last attempt (negative: killed by that signal; ``None``: it never
    ran, or its worker was lost); ``error`` says why it failed; ``output`` is the tail of its
    stdout and stderr."""

    id: str
    ok: bool
    attempts: int
    returncode: Optional[int] = None
    seconds: float = 0.0
    error: Optional[str] = None
    output: str = ""


@dataclass
class SweepResult:
    """Every job's :class:`JobResult` in list order, the merge's (``None`` when it could not
    run: an artefact job failed), and the report the merge wrote."""

    jobs: List[JobResult]
    merge: Optional[JobResult]
    out: Path

    @property
    def failed(self) -> List[JobResult]:
        """The jobs, merge included, that did not succeed."""
        every = self.jobs + ([self.merge] if self.merge else [])
        return [j for j in every if not j.ok]

    @property
    def report(self) -> Optional[Path]:
        """``report.md`` of the merge, when it ran."""
        return self.out / "report.md" if self.merge and self.merge.ok else None


def find_binary(binary: Optional[str] = None) -> str:
    """The ``dreamitate`` binary: ``binary`` if given, else ``$DREAMITATE_BIN``, else the one
    on ``PATH``. Raises :class:`FileNotFoundError` naming what was tried."""
    tried = [b for b in (binary, os.environ.get("DREAMITATE_BIN")) if b]
    for b in tried:
        if os.path.isfile(b) and os.access(b, os.X_OK):
            return b
    found = shutil.which("dreamitate")
    if found:
        return found
    raise FileNotFoundError(
        "the dreamitate binary was not found (tried "
        + ", ".join(tried + ["dreamitate on PATH"])
        + "): build it with `cargo build --release -p dreamitate` and pass its path or set "
        "DREAMITATE_BIN"
    )


def list_jobs(experiment_args: Sequence[str], binary: Optional[str] = None) -> List[Job]:
    """The jobs of ``dreamitate experiment EXPERIMENT_ARGS`` (the merge last), as
    ``--list-jobs`` prints them; writes nothing. Raises :class:`RuntimeError` with the
    command's message when the arguments are refused."""
    exe = find_binary(binary)
    p = subprocess.run(
        [exe, "experiment", *experiment_args, "--list-jobs"],
        capture_output=True,
        text=True,
    )
    if p.returncode != 0:
        raise RuntimeError(f"dreamitate experiment --list-jobs failed: {p.stderr.strip()}")
    return [Job.from_json(line) for line in p.stdout.splitlines() if line.strip()]


class JobError(RuntimeError):
    """A job's process did not succeed; ``returncode`` is its exit status."""

    def __init__(self, message: str, returncode: int):
        super().__init__(message)
        self.returncode = returncode

    def __reduce__(self) -> Tuple[type, Tuple[str, int]]:  # Ray sends it back pickled
        return (type(self), (self.args[0], self.returncode))


class JobDied(JobError):
    """A job's process was killed by a signal (the OOM killer, a preemption): a negative
    ``returncode``."""


class JobFailed(JobError):
    """A job's process exited with a non-zero status."""


def _run_one(command: Sequence[str], cpus: int, cwd: Optional[str]) -> Dict[str, Any]:
    """The body of one Ray task: runs the job's command with its thread pool sized to the
    task's cores, and raises when it dies or fails (so that the driver retries it)."""
    env = dict(os.environ, RAYON_NUM_THREADS=str(cpus))
    start = time.monotonic()
    p = subprocess.run(
        list(command),
        cwd=cwd if cwd and os.path.isdir(cwd) else None,
        env=env,
        capture_output=True,
        text=True,
    )
    output = (p.stdout + p.stderr)[-TAIL_CHARS:]
    if p.returncode < 0:
        try:
            name = signal.Signals(-p.returncode).name
        except ValueError:
            name = ""
        message = f"killed by signal {-p.returncode} {name}".rstrip()
        raise JobDied(f"{message}\n{output}", p.returncode)
    if p.returncode != 0:
        raise JobFailed(f"exit status {p.returncode}\n{output}", p.returncode)
    return {"seconds": time.monotonic() - start, "output": output}


def run_jobs(
    jobs: Sequence[Job],
    *,
    max_cpus: Optional[int] = None,
    attempts: int = ATTEMPTS,
    cwd: Optional[str] = None,
    on_result: Optional[Callable[[JobResult], None]] = None,
) -> List[JobResult]:
    """Runs ``jobs`` on the Ray instance this process is connected to (``ray.init`` first;
    one is started locally if none is), each as a task with ``num_cpus`` = its ``cpus``
    (capped at ``max_cpus``, by default the largest live node's cores), submitted once every
    job it needs succeeded. A job that dies or fails runs again, up to ``attempts`` times in
    all; a job whose needed job failed is not run. ``cwd`` is where the commands run (default:
    this process's folder; relative paths in the commands are relative to it). Returns one
    :class:`JobResult` per job, in the order given; ``on_result`` is called as each one is
    settled."""
    import ray

    if not ray.is_initialized():
        ray.init()
    if max_cpus is None:
        alive = [n for n in ray.nodes() if n.get("Alive")]
        cores = [int(n.get("Resources", {}).get("CPU", 1)) for n in alive]
        max_cpus = max(cores) if cores else 1
    max_cpus = max(1, int(max_cpus))
    cwd = cwd or os.getcwd()
    ids = [j.id for j in jobs]
    if len(set(ids)) != len(ids):
        repeated = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError("job ids repeat: " + ", ".join(repeated))
    by_id = {j.id: j for j in jobs}
    for j in jobs:
        unknown = [n for n in j.needs if n not in by_id]
        if unknown:
            raise ValueError(f"job {j.id} needs unknown job(s) {', '.join(unknown)}")

    # No retries inside Ray: the driver retries, so that a dead worker and a failed command
    # are counted alike, and each result says how many attempts it took.
    task = ray.remote(max_retries=0, retry_exceptions=False)(_run_one)
    results: Dict[str, JobResult] = {}
    tries: Dict[str, int] = {j.id: 0 for j in jobs}
    pending: Dict[Any, Job] = {}

    def settle(r: JobResult) -> None:
        results[r.id] = r
        if on_result:
            on_result(r)

    def submit(j: Job) -> None:
        tries[j.id] += 1
        cpus = min(max(1, j.cpus), max_cpus)
        ref = task.options(num_cpus=cpus, name=j.id).remote(j.command, cpus, cwd)
        pending[ref] = j

    def submit_ready() -> None:
        for j in jobs:
            if j.id in results or tries[j.id] > 0:
                continue
            failed = [n for n in j.needs if n in results and not results[n].ok]
            if failed:
                why = "not run: needed job(s) failed: " + ", ".join(failed)
                settle(JobResult(j.id, False, 0, error=why))
            elif all(n in results for n in j.needs):
                submit(j)

    submit_ready()
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        ref = done[0]
        j = pending.pop(ref)
        try:
            out = ray.get(ref)
            settle(JobResult(j.id, True, tries[j.id], 0, out["seconds"], None, out["output"]))
        except Exception as e:  # a Ray task error, a lost worker or node
            cause = getattr(e, "cause", None) or e
            code = getattr(cause, "returncode", None)
            if tries[j.id] < attempts:
                submit(j)
            else:
                text = str(cause)
                settle(
                    JobResult(
                        j.id,
                        False,
                        tries[j.id],
                        code,
                        error=text.split("\n", 1)[0] or type(cause).__name__,
                        output=text[-TAIL_CHARS:],
                    )
                )
        submit_ready()
    # Jobs never submitted: their needs could not be met (a cycle, which the list never has).
    for j in jobs:
        if j.id not in results:
            settle(JobResult(j.id, False, 0, error="not run: its needed jobs never finished"))
    return [results[i] for i in ids]


def run_sweep(
    experiment_args: Sequence[str],
    *,
    binary: Optional[str] = None,
    jobs: Optional[Sequence[Job]] = None,
    max_cpus: Optional[int] = None,
    attempts: int = ATTEMPTS,
    cwd: Optional[str] = None,
    on_result: Optional[Callable[[JobResult], None]] = None,
) -> SweepResult:
    """Runs ``dreamitate experiment EXPERIMENT_ARGS`` as a sweep on Ray: its jobs
    (:func:`list_jobs`, or ``jobs`` as given, the merge last) through :func:`run_jobs`, then
    the merge once every artefact job succeeded. ``binary`` is the path of ``dreamitate``,
    here and on the workers (default: :func:`find_binary`; :meth:`Job.with_binary` changes it
    for given ``jobs``). The merge fails only if it cannot read
    the artefacts; failed learning runs are in its report. See :func:`run_jobs` for the other
    arguments."""
    listed = list(jobs) if jobs is not None else list_jobs(experiment_args, binary)
    merges = [j for j in listed if j.kind == "merge"]
    work = [j for j in listed if j.kind != "merge"]
    if len(merges) != 1 or not work:
        raise ValueError(
            f"a job list has jobs and one merge line; this one has {len(work)} jobs and "
            f"{len(merges)} merge lines"
        )
    merge_job = merges[0]
    out = Path(cwd or os.getcwd()) / merge_job.out
    results = run_jobs(
        work, max_cpus=max_cpus, attempts=attempts, cwd=cwd, on_result=on_result
    )
    merged = None
    if all(r.ok for j, r in zip(work, results) if j.phase < 2):
        # The merge needs the artefact jobs alone: a lost learning run is reported by it.
        merged = run_jobs(
            [replace(merge_job, needs=())],
            max_cpus=max_cpus,
            attempts=attempts,
            cwd=cwd,
            on_result=on_result,
        )[0]
    return SweepResult(results, merged, out)
