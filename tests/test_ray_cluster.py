"""A real two-node Ray cluster on this machine (rules.md#ray-local): the head in one network
namespace, a worker node in another, joined by a veth pair. A sweep with --address runs on
both nodes, and killing the second node mid-sweep loses no job (Ray retries its tasks on
the head). The test makes and removes the namespaces and ends the nodes by the pids it
started (never `ray stop`, which would end other people's Ray too)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import yaml

from pipeline.run.manifest import read_manifest, read_starts, state_on_disk
from pipeline.run.processes import alive, descendants, end

REPO = Path(__file__).resolve().parents[1]
RAY = str(Path(sys.executable).with_name("ray"))
FAKE_JOB = f"{Path(__file__).with_name('sweep_fake_job.py')}:run_job"
PORT = 6399


def _netns_unavailable() -> str | None:
    if os.geteuid() != 0:
        return "needs root to create network namespaces"
    if shutil.which("ip") is None:
        return "`ip` (iproute2) is not installed"
    if subprocess.run(["ip", "netns", "list"], capture_output=True).returncode != 0:
        return "`ip netns` is not available here"
    return None


pytestmark = pytest.mark.skipif(_netns_unavailable() is not None,
                                reason=_netns_unavailable() or "")


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


def _wait_for(predicate, timeout: float, what: str, logs: list[Path]) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.1)
    tails = "\n".join(f"--- {p}\n{p.read_text()[-3000:]}" for p in logs if p.exists())
    pytest.fail(f"timed out after {timeout} s waiting for {what}\n{tails}")


class Cluster:
    """Two namespaces, a head node and one worker node (1 CPU each)."""

    def __init__(self) -> None:
        tag = os.getpid() % 10_000
        self.ns = (f"fph{tag}", f"fpw{tag}")
        subnet = 10 + os.getpid() % 240  # distinct per test run, inside 10.213/16
        self.ips = (f"10.213.{subnet}.1", f"10.213.{subnet}.2")
        self.address = f"{self.ips[0]}:{PORT}"
        self.tmp = Path(tempfile.mkdtemp(prefix="fpray", dir="/tmp"))  # short: socket paths
        self.nodes: list[subprocess.Popen] = []
        self.env = {**os.environ, "RAY_AUTH_MODE": "disabled",
                    # notice a dead node within a few seconds (defaults: ~30 s)
                    "RAY_health_check_initial_delay_ms": "1000",
                    "RAY_health_check_period_ms": "1000",
                    "RAY_health_check_timeout_ms": "1000",
                    "RAY_health_check_failure_threshold": "3"}
        self.env.pop("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", None)

    def make_network(self) -> None:
        head, worker = self.ns
        veth = (f"{head}a", f"{worker}b")
        _ip("netns", "add", head)
        _ip("netns", "add", worker)
        _ip("link", "add", veth[0], "type", "veth", "peer", "name", veth[1])
        for ns, dev, ip in zip(self.ns, veth, self.ips, strict=True):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", f"{ip}/24", "dev", dev)
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up")

    def start_node(self, index: int) -> subprocess.Popen:
        ns, ip = self.ns[index], self.ips[index]
        join = (["--head", f"--port={PORT}", "--include-dashboard=false"] if index == 0
                else [f"--address={self.address}"])
        log = self.tmp / f"node{index}.log"
        node = subprocess.Popen(
            ["ip", "netns", "exec", ns, RAY, "start", *join, f"--node-ip-address={ip}",
             "--num-cpus=1", f"--temp-dir={self.tmp / f'n{index}'}", "--disable-usage-stats",
             "--block"], env=self.env, stdout=log.open("w"), stderr=subprocess.STDOUT,
            start_new_session=True, cwd=REPO)
        self.nodes.append(node)
        _wait_for(lambda: "Ray runtime started" in log.read_text(), 90,
                  f"Ray node {index} to start", [log])
        return node

    def kill_node(self, node: subprocess.Popen) -> None:
        """A hard failure: SIGKILL the node's `ray start` and every process under it."""
        pids = [node.pid, *descendants(node.pid)]
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        node.wait()
        end(pids, wait_s=2)

    def close(self) -> None:
        for node in reversed(self.nodes):
            if node.poll() is None:
                pids = descendants(node.pid)
                node.send_signal(signal.SIGTERM)  # `ray start --block` stops its processes
                try:
                    node.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    node.kill()
                    node.wait()
                end(pids, wait_s=5)
        for ns in self.ns:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)  # takes the veth too
        shutil.rmtree(self.tmp, ignore_errors=True)


@pytest.fixture(scope="module")
def cluster():
    c = Cluster()
    try:
        c.make_network()
        c.start_node(0)
        c.start_node(1)
        yield c
    finally:
        c.close()


@pytest.mark.slow
def test_sweep_on_two_nodes_survives_losing_one(cluster: Cluster, tmp_path: Path) -> None:
    raw = {"name": "cluster", "defaults": {"n_robots": 8, "n_humans": 2, "steps": 40},
           "grid": {"tasks": ["ball_balance"], "networks": ["always", "mixed_scarce"],
                    "policies": ["random", "asa"], "seeds": [0, 1]},
           "overrides": [{"set": {"fault": {"delay_s": 1.0}}}]}
    cfg = tmp_path / "cluster.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    out = tmp_path / "out"
    log = tmp_path / "driver.log"
    driver = subprocess.Popen(
        ["ip", "netns", "exec", cluster.ns[0], sys.executable, "-m", "pipeline.cli", "sweep",
         str(cfg), "--out", str(out), "--address", cluster.address, "--max-parallel", "2",
         "--no-tracking", "--no-aggregate", "--job-fn", FAKE_JOB],
        env=cluster.env, cwd=REPO, stdout=log.open("w"), stderr=subprocess.STDOUT,
        start_new_session=True)
    logs = [log, cluster.tmp / "node0.log", cluster.tmp / "node1.log"]
    try:
        def nodes_seen() -> dict[str, set[str]]:
            seen: dict[str, set[str]] = {}
            for folder in (out / "jobs").glob("*") if (out / "jobs").exists() else []:
                for start in read_starts(folder):
                    seen.setdefault(start["node"], set()).add(folder.name)
            return seen

        def second_node_busy() -> bool:
            # A job started on node 2 and not finished there yet: kill it mid-job.
            return any(state_on_disk(out / "jobs" / j, j, 40) != "done"
                       for j in nodes_seen().get(cluster.ips[1], ()))

        _wait_for(second_node_busy, 120, "a job running on the second node", logs)
        on_second = set(nodes_seen()[cluster.ips[1]])
        cluster.kill_node(cluster.nodes[1])
        killed_at = time.monotonic()
        assert not alive(cluster.nodes[1].pid)
        driver.wait(timeout=180)
        print(f"driver finished {time.monotonic() - killed_at:.1f} s after the node was killed")
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
    output = log.read_text()
    assert driver.returncode == 0, output

    manifest = read_manifest(out)
    assert manifest["counts"]["done"] == 8 and manifest["counts"]["failed"] == 0
    assert manifest["driver"]["address"] == cluster.address
    for job_id in manifest["jobs"]:
        assert state_on_disk(out / "jobs" / job_id, job_id, 40) == "done"
    seen = nodes_seen()
    assert set(seen) == set(cluster.ips)  # both nodes ran jobs
    # The job(s) cut off on the second node were retried, and finished, on the head.
    cut = [j for j in on_second if len(read_starts(out / "jobs" / j)) > 1]
    assert cut, "no job was running on the second node when it was killed"
    for job_id in cut:
        starts = read_starts(out / "jobs" / job_id)
        assert starts[0]["node"] == cluster.ips[1] and starts[-1]["node"] == cluster.ips[0]
    summary = json.loads((out / "jobs" / cut[0] / "summary.json").read_text())
    assert summary["job_id"] == cut[0]
