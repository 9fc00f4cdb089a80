"""The batch commands on Ray: a real local cluster (a head and a worker node on loopback,
started by the test) writes the local pool's sweep.csv bit for bit; a failed grid point
is named and the others go on, on either executor."""

from __future__ import annotations

import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import msgspec
import pytest

from gateway.session import free_tcp_port
from pricemaker.executor import LocalExecutor, RayExecutor, TasksFailed
from pricemaker.sweep import sweep

ray = pytest.importorskip("ray", reason="Ray is the optional extra: pip install -e '.[ray]'")
RAY = Path(sys.executable).with_name("ray")


def short(config, days: int = 3):
    return msgspec.structs.replace(config, data=msgspec.structs.replace(
        config.data, end=datetime(2018, 6, 2 + days)))


@pytest.fixture(scope="module")
def ray_cluster():
    """A head node and a worker node, one CPU each, on 127.0.0.1, with a token of their
    own; stopped (their process groups) after the module."""
    base = Path(tempfile.mkdtemp(prefix="pmray-", dir="/tmp"))  # short: Ray's socket paths
    token = base / "token"
    token.write_text(secrets.token_hex(32))
    env = dict(os.environ, RAY_AUTH_TOKEN_PATH=str(token), RAY_USAGE_STATS_ENABLED="0")
    port = free_tcp_port()
    common = ["--node-ip-address=127.0.0.1", "--num-cpus=1", "--object-store-memory=100000000",
              "--disable-usage-stats", "--block"]
    procs = [subprocess.Popen([str(RAY), "start", "--head", f"--port={port}",
                               "--include-dashboard=false", f"--temp-dir={base / 'r'}", *common],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)]
    address = f"127.0.0.1:{port}"
    old = os.environ.get("RAY_AUTH_TOKEN_PATH")
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)
    try:
        deadline = time.monotonic() + 90
        while subprocess.run([str(RAY), "status", f"--address={address}"], env=env,
                             capture_output=True).returncode != 0:
            assert time.monotonic() < deadline, "the Ray head did not come up"
            time.sleep(1)
        procs.append(subprocess.Popen([str(RAY), "start", f"--address={address}", *common],
                                      env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, start_new_session=True))
        ray.init(address=address, log_to_driver=False)
        while len([n for n in ray.nodes() if n["Alive"]]) < 2:
            assert time.monotonic() < deadline, "the Ray worker node did not join"
            time.sleep(0.5)
        ray.shutdown()
        yield address
    finally:
        if ray.is_initialized():
            ray.shutdown()
        for p in reversed(procs):  # `ray start --block` stops its node on SIGTERM
            p.terminate()
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, 9)
            try:  # nothing of the node left behind
                os.killpg(p.pid, 9)
            except ProcessLookupError:
                pass
        if old is None:
            os.environ.pop("RAY_AUTH_TOKEN_PATH", None)
        else:
            os.environ["RAY_AUTH_TOKEN_PATH"] = old
        shutil.rmtree(base, ignore_errors=True)


def test_the_sweep_on_ray_writes_the_local_pools_csv(paper_config, tmp_path, ray_cluster):
    grid = dict(regions=("SA1", "VIC1"), powers_mw=(100.0, 300.0), durations_h=(2.0,),
                controllers=("mpc", "mpc_dp_learned"))
    cfg = short(paper_config)
    seen: list[str] = []
    sweep(cfg, tmp_path / "local", executor=LocalExecutor(2), **grid)
    sweep(cfg, tmp_path / "ray", executor=RayExecutor(ray_cluster),
          progress=lambda done, total, label, failure: seen.append(label), **grid)
    local = (tmp_path / "local" / "sweep.csv").read_bytes()
    assert (tmp_path / "ray" / "sweep.csv").read_bytes() == local
    assert local.count(b"\n") == 1 + 4 * 3  # header; 4 points x (2 controllers + oracle)
    assert sorted(seen) == sorted(["SA1 100 MW x 2 h", "SA1 300 MW x 2 h", "VIC1 100 MW x 2 h",
                                   "VIC1 300 MW x 2 h"])  # progress, as tasks finished


def test_aemos_predispatch_travels_with_its_dataset_to_the_cluster(tmp_path, ray_cluster):
    """January 2021 on AEMO's pre-dispatch (and corrected): the table beside the dataset
    goes to the workers with it (before, a worker's config pointed at a copy of the
    dataset with no table beside it), and the sweep equals the local pool's."""
    import msgspec

    from foundation.config import load_config
    from tests.conftest import REPO

    cfg = load_config(REPO / "configs" / "history-2021-01.yaml")
    cfg = msgspec.structs.replace(cfg, data=msgspec.structs.replace(
        cfg.data, end=cfg.data.start.replace(day=cfg.data.start.day + 2)))
    grid = dict(regions=("SA1",), powers_mw=(300.0,), durations_h=(3.43,),
                controllers=("mpc_dp_learned",),
                forecasts=("predispatch", "predispatch_corrected"))
    sweep(cfg, tmp_path / "local", executor=LocalExecutor(2), **grid)
    sweep(cfg, tmp_path / "ray", executor=RayExecutor(ray_cluster), **grid)
    local = (tmp_path / "local" / "sweep.csv").read_text()
    assert (tmp_path / "ray" / "sweep.csv").read_text() == local
    assert local.count("predispatch_corrected") >= 1 and local.count("\n") == 1 + 2 * 2


def test_ray_tasks_run_on_both_nodes_with_the_dataset_sent_by_value(ray_cluster):
    from pricemaker.executor import _read_dataset

    ray.init(address=ray_cluster, log_to_driver=False)
    try:
        @ray.remote(num_cpus=1)
        def where(blob):
            import time as t

            from pricemaker.executor import _materialise

            t.sleep(1.0)  # hold the CPU: the next task goes to the other node
            return ray.get_runtime_context().get_node_id(), str(_materialise(blob))

        blob = ray.put(_read_dataset(None))
        got = ray.get([where.remote(blob) for _ in range(4)])
    finally:
        ray.shutdown()
    assert len({node for node, _ in got}) == 2
    for _, path in got:  # written on the worker, not the shipped package's file
        assert "pricemaker-data-" in path


@pytest.mark.parametrize("where", ["local", "ray"])
def test_a_failed_point_is_named_and_the_others_go_on(paper_config, tmp_path, where,
                                                      request):
    executor = LocalExecutor(2) if where == "local" else \
        RayExecutor(request.getfixturevalue("ray_cluster"))
    with pytest.raises(TasksFailed) as failed:
        # 200,000 MW is beyond any battery the config takes: that point's task raises.
        sweep(short(paper_config, 1), tmp_path, regions=("SA1",),
              powers_mw=(100.0, 200_000.0), durations_h=(1.0,), controllers=("mpc",),
              executor=executor)
    (f,) = failed.value.failures
    assert f.label == "SA1 200000 MW x 1 h" and "max_discharge_mw" in f.error
    rows = (tmp_path / "sweep.csv").read_text().splitlines()
    assert len(rows) == 3 and all(",100.0," in r for r in rows[1:])  # the other point's


def test_heldout_on_ray_equals_the_local_pool(paper_config, tmp_path, ray_cluster):
    """A policy learner (torch on the worker nodes) on two seeds, with its supervisor."""
    from pricemaker.heldout import heldout

    cfg = short(paper_config)
    kw = dict(controllers=("supervised_ac", "mpc"), seeds=2)
    heldout(cfg, datetime(2018, 6, 4), tmp_path / "local", executor=LocalExecutor(2), **kw)
    heldout(cfg, datetime(2018, 6, 4), tmp_path / "ray", executor=RayExecutor(ray_cluster), **kw)
    assert (tmp_path / "ray" / "heldout.json").read_bytes() == \
        (tmp_path / "local" / "heldout.json").read_bytes()


def test_the_sweep_command_on_ray_and_its_failures(tmp_path, ray_cluster):
    from tests.conftest import PAPER_CONFIG
    from tests.services.helpers import start, write_config

    cfg = write_config(tmp_path, end="2018-06-03T00:00:00")
    common = ["sweep", "--config", str(cfg), "--regions", "SA1", "--duration-h", "2",
              "--controllers", "mpc"]
    ok = start("ray", tmp_path, *common, "--power-mw", "100", "--out", str(tmp_path / "a"),
               "--executor", "ray", "--ray-address", ray_cluster)
    assert ok.wait(300) == 0, ok.output()[-3000:]
    assert "[1/1] SA1 100 MW x 2 h: done" in ok.output()
    bad = start("bad", tmp_path, *common, "--power-mw", "100", "200000",
                "--out", str(tmp_path / "b"))
    assert bad.wait(300) == 1, bad.output()[-3000:]
    assert "pricemaker: task SA1 200000 MW x 2 h failed: ValidationError" in bad.output()
    assert "(without the failed points)" in bad.output()
    lone = start("lone", tmp_path, *common, "--power-mw", "100", "--out", str(tmp_path / "c"),
                 "--ray-address", ray_cluster)
    assert lone.wait(60) == 2 and "--ray-address needs --executor ray" in lone.output()
    assert PAPER_CONFIG.exists()
