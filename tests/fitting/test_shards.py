"""One fit across a Dask LocalCluster: its targets sharded over the workers, each of which
loads, traces and shades its own; the client adds their sums. The result is the
single-process fit's, to float64 rounding, and a worker lost mid-fit costs no wrong
answer: the fit goes on in the client's process and says at which evaluation."""

from __future__ import annotations

import dataclasses
import os
import pathlib
import time

import numpy as np
import pytest

import lumo
from lumo.errors import SpecError
from lumo.fitting import residuals

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=":0", processes=True) as cluster:
        yield cluster


def _spec(root, coarse: bool = False):
    spec = lumo.load_spec(root / "fits" / "cooktorrance_sphere.toml")  # 5 targets
    return spec.replace(solver=dataclasses.replace(spec.solver, coarse=coarse))


@pytest.fixture(scope="module")
def alone(root):
    """The fit in this process, without coarse steps."""
    return lumo.fit(_spec(root))


def _values(result):
    return {name: np.asarray(p["value"]) for name, p in result.parameters.items()}


def _same_fit(sharded, alone):
    assert sharded.status == alone.status == "successful"
    assert (sharded.steps, sharded.renders) == (alone.steps, alone.renders)
    for name, value in _values(alone).items():
        np.testing.assert_allclose(_values(sharded)[name], value, rtol=1e-9, err_msg=name)
    np.testing.assert_allclose([h["loss"] for h in sharded.history],
                               [h["loss"] for h in alone.history], rtol=1e-6)


def test_a_sharded_fit_is_the_single_process_fit(root, cluster, alone):
    with distributed.Client(cluster.scheduler_address) as client:
        sharded = lumo.fit(_spec(root), scheduler=client)
    _same_fit(sharded, alone)
    state = sharded.settings["cluster"]
    assert state["shards"] == [[0, 1, 2], [3, 4]] and state["lost"] is None
    assert "coarse" not in sharded.history[0]


def test_coarse_steps_are_sharded_too(root, cluster, monkeypatch):
    # The suite's films are small: lowered, so that the coarse steps run.
    monkeypatch.setattr(residuals, "COARSE_PIXELS", 2048)
    alone = lumo.fit(_spec(root, coarse=True))
    sharded = lumo.fit(_spec(root, coarse=True), scheduler=cluster.scheduler_address)
    _same_fit(sharded, alone)
    assert sharded.history[0]["coarse"] == 2 and sharded.settings["cluster"]["lost"] is None


@pytest.mark.parametrize("known", [False, True], ids=["at once", "once the scheduler knows"])
def test_a_worker_lost_mid_fit_leaves_the_fit_to_the_client(root, cluster, alone, known):
    """The worker of the last shard is killed after step 2's evaluation (the fit's third),
    and the next evaluation finds it gone: whether the scheduler has told the client
    (`known`: the kill waits for it, and the actor's handle raises) or not yet (the call
    to the worker fails), the loss is found at evaluation 4, not at a time."""
    with distributed.Client(cluster.scheduler_address) as client:
        client.wait_for_workers(2, timeout=60)
        pids = client.run(os.getpid)
        address = sorted(pids)[-1]  # the worker of the last shard
        victim = pids[address]

        def kill(entry):
            if entry["step"] == 2:
                os.kill(victim, 9)
                if known:
                    deadline = time.monotonic() + 60
                    while address in client.scheduler_info(n_workers=-1)["workers"]:
                        assert time.monotonic() < deadline, "the scheduler missed the kill"
                        time.sleep(0.05)

        sharded = lumo.fit(_spec(root), scheduler=client, on_step=kill)
        client.wait_for_workers(2, timeout=60)  # its nanny starts it again
    _same_fit(sharded, alone)
    state = sharded.settings["cluster"]
    assert state["lost"] == 4  # the evaluation after the kill
    assert "targets [3, 4] was lost" in state["error"]


def test_adam_is_refused(root, cluster):
    spec = _spec(root)
    spec = spec.replace(solver=dataclasses.replace(spec.solver, method="adam"))
    with pytest.raises(SpecError, match="solver.method.*optimistix methods"):
        lumo.fit(spec, scheduler=cluster.scheduler_address)


def test_the_command_line_says_where_the_targets_went(root, cluster, capsys):
    from lumo.cli import main

    path = root / "fits" / "cooktorrance_sphere.toml"
    assert main(["fit", str(path), "--quiet", "--scheduler", cluster.scheduler_address]) == 0
    assert "targets sharded over 2 Dask workers: [[0, 1, 2], [3, 4]]" in capsys.readouterr().out


def test_a_shard_bounds_its_traces_by_its_workers_memory(cluster):
    """Where the fit file gives no `memory_limit`, a shard takes its Dask worker's (half
    of it for the traces it keeps), not its host's half: workers that share a host
    share its memory."""
    from lumo.fitting.shards import _worker_memory

    with distributed.Client(cluster.scheduler_address) as client:
        limits = {w["memory_limit"] for w in client.scheduler_info()["workers"].values()}
        assert client.submit(_worker_memory, pure=False).result() in limits
    assert _worker_memory() is None  # not on a worker: the fit's default


def test_the_spec_sent_to_the_workers_has_absolute_paths(root, monkeypatch):
    """A fit file named from the checkout (`fits/...`) holds paths relative to the
    client's folder; what the workers are sent holds them resolved."""
    monkeypatch.chdir(root)
    spec = lumo.load_spec("fits/cooktorrance_sphere.toml")
    assert not pathlib.Path(spec.scene).is_absolute()  # the case
    sent = spec.resolved()
    assert sent.inputs == tuple(str(pathlib.Path(p).resolve()) for p in spec.inputs)
    assert all(pathlib.Path(p).is_absolute() for p in sent.inputs)
    assert dataclasses.replace(sent, scene=spec.scene, source=spec.source) == spec


@pytest.fixture(scope="module")
def elsewhere(tmp_path_factory):
    """A cluster whose workers run in a folder of their own, not the client's."""
    folder = tmp_path_factory.mktemp("workers")
    here = os.getcwd()
    os.chdir(folder)
    try:
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1,
                                           host="127.0.0.1", dashboard_address=":0",
                                           processes=True)
    finally:
        os.chdir(here)
    with cluster:
        yield cluster


def test_a_fit_from_a_relative_path_runs_on_workers_in_another_folder(root, elsewhere,
                                                                       monkeypatch):
    """The trial's case: `lumo fit fits/cooktorrance_sphere.toml --scheduler ...` from
    the checkout, the workers started elsewhere."""
    monkeypatch.chdir(root)
    spec = lumo.load_spec("fits/cooktorrance_sphere.toml")
    spec = spec.replace(solver=dataclasses.replace(spec.solver, max_steps=2, coarse=False))
    result = lumo.fit(spec, scheduler=elsewhere.scheduler_address)
    assert result.settings["cluster"]["lost"] is None
    assert result.settings["cluster"]["shards"] == [[0, 1, 2], [3, 4]]


def test_a_file_a_worker_cannot_read_names_the_worker_and_the_file(root, elsewhere, tmp_path):
    from lumo.fitting.shards import Shards

    spec = _spec(root).replace(scene=tmp_path / "gone.xml")
    with distributed.Client(elsewhere.scheduler_address) as client:
        with pytest.raises(lumo.SceneError, match=r"the Dask worker tcp://127\.0\.0\.1:\d+ "
                           r"holding targets \[0, 1, 2\]: .*gone\.xml: no such scene file"):
            Shards(client, spec, None)
