"""Connecting a sweep's driver to Ray: join a cluster at `--address` (checked with a short
TCP probe first, joined within a bounded time) or start a local Ray kept wholly on
127.0.0.1; and how many jobs the cluster holds at once."""

from __future__ import annotations

import os
import socket
import sys
import threading

import ray

RAY_TCP_TIMEOUT_S = 3.0  # the TCP probe of --address before Ray is asked to join
RAY_CONNECT_TIMEOUT_S = 60.0  # the most ray.init may take to join a cluster


class RayConnectError(RuntimeError):
    """--address is malformed, unreachable, or not a Ray cluster that answers in time."""


def parse_ray_address(address: str) -> tuple[str, int] | None:
    """(host, port) of a `HOST:PORT` (or `ray://HOST:PORT`) address; None for Ray's own
    `auto` and `local`. Raises RayConnectError naming the address and what is wrong."""
    if address in ("auto", "local"):
        return None
    text = address.removeprefix("ray://")
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")  # [::1]:6379
    example = "e.g. 127.0.0.1:6379 (the head's `ray start --head --port`)"
    if not sep or not host:
        raise RayConnectError(f"--address {address!r} is not HOST:PORT; {example}")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise RayConnectError(f"--address {address!r}: port {port!r} is not a number in "
                              f"1-65535; expected HOST:PORT, {example}")
    return host, int(port)


def check_ray_address(address: str, timeout_s: float = RAY_TCP_TIMEOUT_S) -> None:
    """A short TCP connect to the cluster's address before Ray is asked to join it (Ray
    itself retries a dead address for minutes). Raises RayConnectError naming it."""
    parsed = parse_ray_address(address)
    if parsed is None:
        return
    host, port = parsed
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        reason = "no answer" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
        raise RayConnectError(
            f"cannot reach the Ray cluster at {address}: {reason} (TCP connect to {host} "
            f"port {port}, {timeout_s:g} s); start it with `ray start --head --port={port}` "
            f"on that host, or leave out --address for a local Ray") from None


def _init_bounded(address: str, timeout_s: float) -> None:
    """ray.init(address) in a helper thread, waited for in this one: Ray's connection
    retries block in C++ for tens of seconds, during which neither Ctrl-C nor a timeout
    would reach a ray.init running here. A KeyboardInterrupt stops the wait at once."""
    outcome: dict[str, BaseException | None] = {}

    def join() -> None:
        try:
            ray.init(address=address, log_to_driver=False, logging_level="ERROR")
            outcome["error"] = None
        except BaseException as exc:  # noqa: BLE001 - handed to the waiting thread
            outcome["error"] = exc

    thread = threading.Thread(target=join, name="ray-init", daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        raise RayConnectError(f"the Ray cluster at {address} did not answer within "
                              f"{timeout_s:g} s (something listens there, but it is not "
                              f"a Ray head that lets this driver join)")
    if outcome["error"] is not None:
        exc = outcome["error"]
        raise RayConnectError(f"cannot join the Ray cluster at {address}: "
                              f"{type(exc).__name__}: {exc}") from None


def connect_ray(address: str | None = None, num_cpus: int | None = None,
                num_gpus: int | None = None,
                timeout_s: float = RAY_CONNECT_TIMEOUT_S) -> bool:
    """Join the cluster at `address`, or start a local Ray kept wholly on 127.0.0.1
    (`num_gpus`: GPUs it declares, default: those it finds; tests declare fake ones).
    Returns True when this call started Ray (the caller shuts it down); does nothing when
    Ray is already initialised in this process. A cluster that is unreachable or does not
    answer within `timeout_s` seconds raises RayConnectError."""
    if ray.is_initialized():
        return False
    from ray._private import ray_constants

    local = address is None
    if not local:
        check_ray_address(address)
    # rules.md#ray-local: on Linux Ray swaps 127.0.0.1 for the interface address and binds it (even
    # with _node_ip_address="127.0.0.1"); RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 keeps a
    # single-node Ray on loopback but refuses other nodes, so it is for local mode only.
    # Ray reads it once at import: set the env var for the processes Ray spawns and the
    # constant for this already-imported one.
    if local:
        os.environ[ray_constants.ENABLE_RAY_CLUSTERS_ENV_VAR] = "0"
    else:
        os.environ.pop(ray_constants.ENABLE_RAY_CLUSTERS_ENV_VAR, None)
    ray_constants.ENABLE_RAY_CLUSTER = not local and sys.platform not in ("darwin", "win32")
    if local:
        try:
            ray.init(num_cpus=num_cpus or os.cpu_count(), num_gpus=num_gpus,
                     include_dashboard=False,
                     log_to_driver=False, logging_level="WARNING")
        except Exception as exc:  # noqa: BLE001 - Ray's own error, said plainly
            raise RayConnectError(f"could not start a local Ray: {type(exc).__name__}: "
                                  f"{str(exc).strip()[:500]} (an overloaded machine can "
                                  "make Ray's start time out; try again, or run one job "
                                  "with `fleetpipe job`)") from None
        addresses = {n["NodeManagerAddress"] for n in ray.nodes()}
        if addresses != {"127.0.0.1"}:
            ray.shutdown()
            raise RuntimeError(f"local Ray is not on loopback (nodes at {sorted(addresses)})")
    else:
        _init_bounded(address, timeout_s)
    return True


def default_parallelism(cpus_per_job: float, gpus_per_job: float) -> int:
    """How many jobs the cluster's CPUs (and GPUs, if asked for) hold at once."""
    resources = ray.cluster_resources()
    slots = int(resources.get("CPU", 1) // cpus_per_job) if cpus_per_job > 0 else 10**6
    if gpus_per_job > 0:
        slots = min(slots, int(resources.get("GPU", 0) // gpus_per_job))
    return max(1, slots)

