"""A tiny experiment swept on a local Ray instance (2 cores): every job runs as a Ray task, the
worker running one job is killed on its first attempt and the job runs again, a job that
always fails is reported with its exit status after its retry, and the merge writes the
report from the jobs' folders. That the merged figures equal a one-machine run's is the Rust
test crates/experiment/tests/shards.rs; here the merge is checked against the runs' own
records."""

import json
import sys
from dataclasses import replace

import pytest
import ray

from dreamitate.sweep import Job, find_binary, list_jobs, run_sweep

# Budgets that leave the learning runs meaningless but every job's code path exercised.
TINY = [
    "--task", "block-on-block",
    "--methods", "ours-spatial,blob",
    "--seeds", "1",
    "--detector-seeds", "1",
    "--iterations", "1",
    "--samples", "3",
    "--eval-starts", "1",
    "--detector-steps", "2",
    "--embed-steps", "2",
]  # fmt: skip

# Run as `python -c DIE_ONCE MARKER COMMAND...`: the first time (no MARKER yet) it kills its
# parent, the Ray worker running the job, as a lost machine would; afterwards it runs COMMAND.
DIE_ONCE = """
import os, signal, sys
marker, command = sys.argv[1], sys.argv[2:]
if not os.path.exists(marker):
    open(marker, "w").close()
    os.kill(os.getppid(), signal.SIGKILL)
    os._exit(1)
os.execv(command[0], command)
"""


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_the_job_list_names_each_job_its_needs_and_its_command(tmp_path):
    args = TINY + ["--out", str(tmp_path / "exp")]
    jobs = list_jobs(args)
    assert [j.id for j in jobs] == [
        "artefacts",
        "detector-d0",
        "run-ours-spatial-d0-s0",
        "run-blob-s0",
        "merge",
    ]
    assert [j.phase for j in jobs] == [0, 1, 2, 2, 3]
    assert jobs[2].needs == ("artefacts", "detector-d0")
    assert jobs[2].info == {"method": "ours_spatial", "detector_seed": 0, "seed": 0}
    assert jobs[1].cpus > jobs[3].cpus >= 1
    assert jobs[2].command[0] == find_binary()
    assert jobs[2].command[-2:] == ("--job", "run-ours-spatial-d0-s0")
    assert jobs[-1].command[-1] == "--merge"
    # Listing writes nothing.
    assert not (tmp_path / "exp").exists()
    with pytest.raises(RuntimeError, match="--seeds"):
        list_jobs(TINY + ["--seeds", "0", "--out", str(tmp_path / "x")])


def test_a_tiny_sweep_retries_a_job_that_died_and_collects_one_that_failed(local_ray, tmp_path):
    out = tmp_path / "exp"
    args = TINY + ["--out", str(out)]
    jobs = list_jobs(args)
    marker = tmp_path / "died-once"
    die_once = (sys.executable, "-c", DIE_ONCE, str(marker))
    jobs = [replace(j, command=die_once + j.command) if j.id == "run-blob-s0" else j for j in jobs]
    broken = Job(
        id="broken",
        phase=2,
        kind="run",
        needs=("artefacts",),
        cpus=1,
        out=str(out),
        command=(sys.executable, "-c", "raise SystemExit(3)"),
    )
    jobs.insert(-1, broken)

    settled = []
    result = run_sweep(args, jobs=jobs, on_result=settled.append)
    by_id = {r.id: r for r in result.jobs}

    assert marker.exists()
    assert by_id["run-blob-s0"].ok and by_id["run-blob-s0"].attempts == 2
    for ok in ["artefacts", "detector-d0", "run-ours-spatial-d0-s0"]:
        assert by_id[ok].ok and by_id[ok].attempts == 1, by_id[ok]
    assert not by_id["broken"].ok
    assert (by_id["broken"].attempts, by_id["broken"].returncode) == (2, 3)
    assert [r.id for r in result.failed] == ["broken"]
    # Every job was settled once, the merge last.
    assert sorted(r.id for r in settled) == sorted(list(by_id) + ["merge"])
    assert settled[-1].id == "merge" and result.merge.ok

    results = json.loads((out / "results.json").read_text())
    runs = {(r["method"], r["detector_seed"], r["seed"]) for r in results["runs"]}
    assert runs == {("ours_spatial", 0, 0), ("blob", None, 0)}
    blob = json.loads((out / "runs" / "blob-s0" / "experiment.json").read_text())
    assert blob["error"] is None and len(blob["success"]) == 1
    summary = {m["method"]: m for m in results["methods"]}
    assert summary["blob"]["runs"] == 1 and summary["blob"]["heldout_mean"] == blob["heldout_success"]
    assert result.report is not None and "| blob |" in result.report.read_text()
