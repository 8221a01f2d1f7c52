"""Batch fitting: local workers and a Dask LocalCluster give the serial results; failures,
crashes and timeouts are recorded and the batch goes on; running again skips what is
finished; a batch killed midway loses nothing finished and resumes.

Most batches here run `hooked_fit` below: the real fit, or, when a case sets
`[scene.set] test_hook`, a stand-in that crashes, raises, hangs or returns at once, so
that the batch machinery is tested in seconds.
"""

import csv
import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import lumo
from lumo.batch import FAILED, BatchError, run_batch
from lumo.fitting.result import FitResult
from lumo.fitting.suite import load_cases
from lumo.io import read_exr

HOOK = f"{__name__}:hooked_fit"
TESTS = pathlib.Path(__file__).resolve().parent
TEMPORARY = re.compile(r"\..+\.[\w-]+\.(json|exr|txt|csv|md)")


def hooked_fit(spec):
    """The fit function of these batches (see the module's docstring).

    `[scene.set] test_gate` (a path) and `test_gated` (a ks truth): a fit whose ks truth
    is above `test_gated` waits until the file `test_gate` exists, so that a test decides
    how many fits finish before it stops a batch, whatever the machine's speed.
    """
    gate, gated = spec.scene_set.get("test_gate"), spec.scene_set.get("test_gated")
    if gate and next(p.truth for p in spec.parameters if p.name == "ks") > gated:
        while not os.path.exists(gate):
            time.sleep(0.02)
    hook = spec.scene_set.get("test_hook")
    if hook is None:  # the scene has no parameter `test_gate`
        return lumo.fit(spec.replace(scene_set={k: v for k, v in spec.scene_set.items()
                                                if k not in ("test_gate", "test_gated")}))
    marker = spec.scene_set.get("test_marker")
    if marker and not os.path.exists(marker):
        pathlib.Path(marker).write_text(str(os.getpid()))  # "I am running this fit"
        time.sleep(spec.scene_set.get("test_marker_delay", 60))
    time.sleep(spec.scene_set.get("test_delay", 0))
    if hook == "segfault":
        os.kill(os.getpid(), signal.SIGSEGV)
    if hook == "raise":
        raise RuntimeError("a bug in the fit")
    if hook == "hang":
        time.sleep(600)
    values = {p.name: p.init if p.truth is None else p.truth for p in spec.parameters}
    images = np.full((len(spec.targets), 4, 4, 3), values.get("ks", 0.5), dtype=np.float32)
    return FitResult(
        status="successful", steps=1, renders=0, seconds=0.0, method=spec.solver.method,
        parameters={p.name: {"value": values[p.name], "init": p.init, "truth": p.truth,
                             "key": p.key} for p in spec.parameters},
        history=[], loss=0.0, images=images, targets=images * 0,
        source=None if spec.source is None else str(spec.source))


BASE = """
[scene]
file = "{scene}"
[scene.set]
resolution = 16
{scene_set}

[[targets]]
synthetic = true
set = {{ light_x = 2, light_y = 2, light_z = 4 }}

[[targets]]
synthetic = true
set = {{ light_x = -3, light_y = 1, light_z = 3 }}

[parameters.ks]
key = "mat.ks"
init = 0.3
bounds = [0.0, 1.0]
truth = 0.4

[parameters.n]
key = "mat.n"
init = 60.0
bounds = [1.0, 1000.0]
truth = 40.0

[solver]
max_steps = 4

[render]
spp = 2

[suite]
"""


def suite(path: pathlib.Path, scene: pathlib.Path, text: str, scene_set: str = "") -> pathlib.Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(BASE.format(scene=scene, scene_set=scene_set) + text)
    return path


def results(output: pathlib.Path) -> dict[str, dict]:
    """Every result.json under `output`, by fit name, read as JSON."""
    return {str(p.parent.relative_to(output)): json.loads(p.read_text())
            for p in output.rglob("result.json")}


def temporaries(output: pathlib.Path) -> list[pathlib.Path]:
    return [p for p in output.rglob(".*") if TEMPORARY.fullmatch(p.name)]


# --------------------------------------------------------------------------------------
# Real fits: the batch's results are the serial ones, locally and on a LocalCluster
# --------------------------------------------------------------------------------------

REAL = """
[[suite.cases]]
name = "default"
[[suite.cases]]
name = "other"
parameters.ks.truth = 0.7
parameters.n.truth = 10.0
[[suite.cases]]
name = "mirror"
scene.set.lobe = "mirror"
[[suite.cases]]
name = "segfault"
scene.set.test_hook = "segfault"
[[suite.cases]]
name = "bad_key"
parameters.n.key = "mat.nn"
"""
REAL_FITS = ("default", "other", "mirror")


@pytest.fixture(scope="module")
def real_suite(tmp_path_factory, phong_scene_path):
    return suite(tmp_path_factory.mktemp("real") / "real.toml", phong_scene_path, REAL)


@pytest.fixture(scope="module")
def serial(real_suite):
    """The real cases, fitted one after another in this process."""
    cases = {c.name.split("/")[1]: c for c in load_cases(real_suite)}
    return {name: lumo.fit(cases[name].spec) for name in REAL_FITS}


def check_against_serial(output: pathlib.Path, serial: dict, report) -> None:
    found = results(output)
    assert set(found) == {f"real/{n}" for n in (*REAL_FITS, "segfault", "bad_key")}
    for name, expected in serial.items():
        got = found[f"real/{name}"]
        assert got["status"] == expected.status
        assert got["steps"] == expected.steps
        assert got["loss"] == expected.loss
        for p, value in expected.values.items():
            assert got["parameters"][p]["value"] == value, (name, p)  # bit for bit
        for i, image in enumerate(expected.images):
            np.testing.assert_array_equal(read_exr(output / "real" / name / f"render_{i}.exr"),
                                          image)
    crash = found["real/segfault"]
    assert crash["status"] == "crashed"
    assert "killed by SIGSEGV" in crash["error"]
    assert crash["parameters"]["ks"] == {"value": None, "init": 0.3, "truth": 0.4,
                                         "key": "mat.ks"}
    assert "Segmentation fault" in (output / "real" / "segfault" / "log.txt").read_text()
    bad = found["real/bad_key"]
    assert bad["status"] == "error"
    assert "no parameter 'mat.nn' (did you mean 'mat.n'?)" in bad["error"]
    assert set(report.failed) == {"real/segfault", "real/bad_key"}
    assert report.exit_code == 1


def test_local_workers_give_the_serial_results(real_suite, serial, tmp_path):
    report = run_batch([real_suite], tmp_path / "out", workers=2, quiet=True,
                       fit_function=HOOK)
    check_against_serial(tmp_path / "out", serial, report)
    assert len(report.ran) == 5 and not report.skipped
    rows = list(csv.DictReader((tmp_path / "out" / "summary.csv").read_text().splitlines()))
    assert [r["fit"] for r in rows] == [f"real/{n}" for n in (*REAL_FITS, "segfault", "bad_key")]
    assert float(rows[1]["ks"]) == serial["other"].values["ks"]
    assert rows[3]["status"] == "crashed" and "SIGSEGV" in rows[3]["error"]
    markdown = (tmp_path / "out" / "summary.md").read_text().splitlines()
    assert markdown[0].startswith("| fit | status | method | steps |")
    assert "ks rel. error" in markdown[0] and len(markdown) == 2 + 5


def test_a_dask_local_cluster_gives_the_serial_results(real_suite, serial, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None, processes=True) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        report = run_batch([real_suite], tmp_path / "out", scheduler=cluster.scheduler_address,
                           quiet=True, fit_function=HOOK)
        # The segfault took only the fit's own process: both Dask workers are still there.
        with distributed.Client(cluster.scheduler_address) as client:
            assert len(client.scheduler_info(n_workers=-1)["workers"]) == 2
    check_against_serial(tmp_path / "out", serial, report)


# --------------------------------------------------------------------------------------
# Failures, resuming, the summary
# --------------------------------------------------------------------------------------

FAKE = """
[[suite.cases]]
name = "ok"
[[suite.cases]]
name = "buggy"
scene.set.test_hook = "raise"
[suite.grid]
"parameters.ks.truth" = [0.1, 0.2]
"""


def test_running_again_skips_finished_fits_and_retries_failed_ones(tmp_path, phong_scene_path):
    path = suite(tmp_path / "fake.toml", phong_scene_path, FAKE, 'test_hook = "fake"')
    out = tmp_path / "out"
    first = run_batch([path], out, quiet=True, fit_function=HOOK)
    ok = ["fake/ok_ks.truth=0.1", "fake/ok_ks.truth=0.2"]
    buggy = ["fake/buggy_ks.truth=0.1", "fake/buggy_ks.truth=0.2"]
    assert first.ran == (*ok, *buggy) and first.failed == tuple(buggy)
    found = results(out)
    assert found[ok[1]]["parameters"]["ks"]["value"] == 0.2
    assert found[buggy[0]]["status"] == "error"
    assert found[buggy[0]]["error"] == "RuntimeError: a bug in the fit"
    assert "Traceback" in (out / buggy[0] / "log.txt").read_text()
    assert not (out / ok[0] / "log.txt").exists()  # printed nothing
    stamps = {n: (out / n / "result.json").stat().st_mtime_ns for n in ok}

    second = run_batch([path], out, quiet=True, fit_function=HOOK)
    assert second.skipped == tuple(ok) and second.ran == tuple(buggy)
    assert {n: (out / n / "result.json").stat().st_mtime_ns for n in ok} == stamps

    # A changed definition runs again; --force runs everything.
    path.write_text(path.read_text().replace('name = "ok"', 'name = "ok"\nrender.seed = 5'))
    third = run_batch([path], out, quiet=True, fit_function=HOOK)
    assert set(third.ran) == {*ok, *buggy} and not third.skipped
    assert json.loads((out / ok[0] / "fit.json").read_text())["definition"]["render"]["seed"] == 5
    fourth = run_batch([path], out, quiet=True, fit_function=HOOK)
    assert fourth.skipped == tuple(ok)
    forced = run_batch([path], out, quiet=True, fit_function=HOOK, force=True)
    assert len(forced.ran) == 4 and not forced.skipped
    assert not temporaries(out)


class HangClock:
    """The batch's clock (`time.monotonic`) in `test_a_crash_or_a_timeout_costs_one_fit`:
    it stands still until the hanging fit has written `marker` ("I am running, and will
    not return"), then jumps past the timeout. The hanging fit times out and no other
    can, however long a worker takes to start or to import this module on a busy
    machine."""

    def __init__(self, marker: pathlib.Path, timeout: float):
        self.marker, self.timeout = marker, timeout

    def monotonic(self) -> float:
        return self.timeout + 1 if self.marker.exists() else 0.0


def test_a_crash_or_a_timeout_costs_one_fit(tmp_path, phong_scene_path, monkeypatch):
    import types

    from lumo.batch import pool, worker

    marker = tmp_path / "hang.pid"
    path = suite(tmp_path / "bad.toml", phong_scene_path, f"""
[[suite.cases]]
name = "segfault"
scene.set.test_hook = "segfault"
[[suite.cases]]
name = "hang"
scene.set.test_hook = "hang"
scene.set.test_marker = "{marker}"
scene.set.test_marker_delay = 600
[[suite.cases]]
name = "after"
""", 'test_hook = "fake"')
    clock = types.SimpleNamespace(monotonic=HangClock(marker, 2).monotonic)
    for module in (pool, worker):  # their `time`, not the process's
        monkeypatch.setattr(module, "time", clock)
    report = run_batch([path], tmp_path / "out", workers=1, timeout=2, quiet=True,
                       fit_function=HOOK)
    found = results(tmp_path / "out")
    assert found["bad/segfault"]["status"] == "crashed"
    assert found["bad/hang"]["status"] == "timeout"
    assert "no result after 2 s" in found["bad/hang"]["error"]
    assert found["bad/hang"]["seconds"] == 3  # by the clock above
    assert found["bad/after"]["status"] == "successful"
    assert report.exit_code == 1


def test_bad_options_and_a_folder_in_use_are_refused(tmp_path, phong_scene_path):
    import fcntl

    path = suite(tmp_path / "s.toml", phong_scene_path, '[[suite.cases]]\nname = "a"\n')
    with pytest.raises(BatchError, match="--workers: expected 1 or more, got 0"):
        run_batch([path], tmp_path / "out", workers=0)
    with pytest.raises(BatchError, match="--timeout"):
        run_batch([path], tmp_path / "out", timeout=0)
    (tmp_path / "out").mkdir(exist_ok=True)
    with open(tmp_path / "out" / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        with pytest.raises(BatchError, match="another lumo batch is writing to this folder"):
            run_batch([path], tmp_path / "out", quiet=True)


@pytest.mark.parametrize("args,message", [
    (["batch", "missing.toml"], "missing.toml: no such fit file or directory"),
    (["batch", "bad.toml"], "bad.toml, field 'suite.grdi': unknown key 'grdi' (did you mean "
                            "'grid'?)"),
    (["batch", "good.toml", "--workers", "0"], "--workers: expected 1 or more"),
    (["batch", "good.toml", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
     "give --workers (local processes) or --scheduler (a Dask cluster), not both"),
    (["batch", "good.toml", "--variant", "llvm_ad_rbg"], "did you mean 'llvm_ad_rgb'"),
])
def test_bad_input_on_the_command_line_is_one_line_and_exit_2(tmp_path, phong_scene_path,
                                                               capsys, monkeypatch, args,
                                                               message):
    from lumo.cli import main

    suite(tmp_path / "good.toml", phong_scene_path, '[[suite.cases]]\nname = "a"\n')
    suite(tmp_path / "bad.toml", phong_scene_path, '[suite.grdi]\n"solver.max_steps" = [1]\n')
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "results").exists() or not any((tmp_path / "results").rglob("*.json"))


# --------------------------------------------------------------------------------------
# Killing a batch midway
# --------------------------------------------------------------------------------------

KILL = """
[suite.grid]
"parameters.ks.truth" = [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5]
"""
KILL_FITS = 10
# The fits that finish before a batch is stopped: those of ks truth <= KILL_GATED; the
# others wait at a gate (`hooked_fit`) that opens only for the second run.
KILL_GATED = 0.15
KILL_FINISHED = 3


def start_batch(path: pathlib.Path, out: pathlib.Path, log: pathlib.Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS),
                                                        os.environ.get("PYTHONPATH", "")])}
    command = [sys.executable, "-m", "lumo.cli", "batch", str(path), "-o", str(out),
               "--workers", "2", "--fit-function", HOOK]
    with log.open("w") as stdout:  # the batch has its own copy
        return subprocess.Popen(command, stdout=stdout, stderr=subprocess.STDOUT, env=env,
                                cwd=path.parent)


def wait_for(condition, seconds: float = 120, what: str = "") -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def finished(out: pathlib.Path) -> dict[str, dict]:
    return {n: r for n, r in results(out).items() if r["status"] not in FAILED}


def check_complete(out: pathlib.Path) -> None:
    """Every result.json is whole: it parses, and the renders it follows are there."""
    for name, result in results(out).items():
        assert {"status", "parameters", "history"} <= set(result), name
        if result["status"] == "successful":
            assert read_exr(out / name / "render_1.exr").shape == (4, 4, 3)
            ks = float(name.split("=")[1])
            assert result["parameters"]["ks"]["value"] == ks  # its own result, in its folder


@pytest.mark.parametrize("kill", ["SIGINT", "SIGTERM", "SIGKILL", "SIGKILL a worker"])
def test_a_batch_killed_midway_keeps_what_finished_and_resumes(tmp_path, phong_scene_path,
                                                               kill):
    psutil = pytest.importorskip("psutil")
    marker, gate = tmp_path / "victim.pid", tmp_path / "gate"
    extra = 'test_hook = "fake"\ntest_delay = 0.1'
    if kill == "SIGKILL a worker":  # one fit tells us its process and waits to be killed
        extra += f'\ntest_marker = "{marker}"'
    else:  # three fits finish; the others wait, running, until the batch is stopped
        extra += f'\ntest_gate = "{gate}"\ntest_gated = {KILL_GATED}'
    path = suite(tmp_path / "kill.toml", phong_scene_path, KILL, extra)
    out = tmp_path / "out"
    batch = start_batch(path, out, tmp_path / "first.log")
    try:
        if kill == "SIGKILL a worker":
            wait_for(marker.exists, what="the victim fit")
            wait_for(lambda: marker.read_text().strip(), what="its pid")
            os.kill(int(marker.read_text()), signal.SIGKILL)
            assert batch.wait(timeout=120) == 1  # one fit crashed; the batch went on
        else:
            wait_for(lambda: len(finished(out)) >= KILL_FINISHED, what="three finished fits")
            workers = psutil.Process(batch.pid).children()
            batch.send_signal(getattr(signal, kill))
            code = batch.wait(timeout=60)
            assert code == {"SIGINT": 130, "SIGTERM": 143, "SIGKILL": -9}[kill]
            # The workers go with the batch, even when it is killed with SIGKILL.
            wait_for(lambda: all(not psutil.pid_exists(w.pid)
                                 or w.status() == psutil.STATUS_ZOMBIE for w in workers),
                     seconds=10, what="the workers to exit")
    finally:
        if batch.poll() is None:
            batch.kill()
            batch.wait()
    log = (tmp_path / "first.log").read_text()
    check_complete(out)
    done = finished(out)
    if kill == "SIGKILL a worker":
        (crashed,) = [r for r in results(out).values() if r["status"] != "successful"]
        assert crashed["status"] == "crashed" and "killed by SIGKILL" in crashed["error"], log
        assert len(done) == KILL_FITS - 1
    else:
        assert len(done) == KILL_FINISHED, log  # it was stopped midway, at the gate
        gate.touch()  # the second run goes through
    if kill in ("SIGINT", "SIGTERM"):
        assert f"stopped by {kill}" in log
        assert not temporaries(out)  # a clean stop leaves none; after SIGKILL, see below
    stamps = {n: (out / n / "result.json").stat().st_mtime_ns for n in done}

    again = start_batch(path, out, tmp_path / "second.log")
    assert again.wait(timeout=120) == 0, (tmp_path / "second.log").read_text()
    log = (tmp_path / "second.log").read_text()
    assert f"{KILL_FITS} fits, {KILL_FITS - len(done)} to run, {len(done)} skipped" in log
    assert len(finished(out)) == KILL_FITS
    assert {n: (out / n / "result.json").stat().st_mtime_ns for n in done} == stamps
    check_complete(out)
    assert not temporaries(out)
    rows = list(csv.DictReader((out / "summary.csv").read_text().splitlines()))
    assert len(rows) == KILL_FITS and {r["status"] for r in rows} == {"successful"}


@pytest.mark.slow
def test_real_fits_killed_midway_resume_to_the_serial_results(tmp_path, phong_scene_path):
    gate = tmp_path / "gate"
    path = suite(tmp_path / "kill.toml", phong_scene_path, KILL,
                 f'test_gate = "{gate}"\ntest_gated = 0.1')  # two fits, then the gate
    out = tmp_path / "out"
    batch = start_batch(path, out, tmp_path / "first.log")
    try:
        wait_for(lambda: len(finished(out)) >= 2, what="two finished fits")
        batch.send_signal(signal.SIGTERM)
        assert batch.wait(timeout=60) == 143
    finally:
        if batch.poll() is None:
            batch.kill()
            batch.wait()
    before = set(finished(out))
    assert len(before) == 2
    gate.touch()
    again = start_batch(path, out, tmp_path / "second.log")
    assert again.wait(timeout=300) == 0, (tmp_path / "second.log").read_text()
    found = results(out)
    assert len(found) == KILL_FITS
    for case in load_cases(path)[::3]:  # a few, against the same fit in this process
        expected = hooked_fit(case.spec)  # lumo.fit, without the gate
        assert found[case.name]["parameters"]["ks"]["value"] == expected.values["ks"]
