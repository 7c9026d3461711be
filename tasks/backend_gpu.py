"""The GPU backend: N worlds of one MuJoCo model stepped by MuJoCo Warp.

Same interface as `tasks.backend_cpu.CpuBackend` (`physics()`, `step(ctrl, nstep)`,
`reset(ids, state)`, `set_ctrl(ids, ctrl)`), so every task function runs unchanged: the worlds live on the device
(`mujoco_warp.Data` with `nworld = N`), and after each control step the four arrays the task
functions read (qpos, qvel, ctrl, sensordata; a few hundred bytes a world) and the worlds'
overflow flags are gathered into one device array and copied to host numpy arrays at once
(one wait for the device a step). Substeps run on the device without a round trip; on CUDA they are
captured once into a CUDA graph and replayed. A reset of a few worlds computes their sensors
on a small Data of its own, so that the other worlds are left exactly as they were (as MuJoCo
C resets one world alone) and the forward costs a few worlds, not all N. Warp also runs on
the CPU (device "cpu"),
which is how the tests exercise this backend on a machine without a GPU.

Numbers: MuJoCo Warp computes in float32 and its solver is not MuJoCo C's, so trajectories
agree with the CPU backend to float32 and solver tolerance, not bit for bit; and on CUDA
contact order is not guaranteed to be the same from run to run. The CPU backend stays the
reference for bit-identical results.
"""

from __future__ import annotations

import warnings

import mujoco
import numpy as np

from tasks.records import Physics, ResetState

_MIRRORED = ("qpos", "qvel", "ctrl", "sensordata")  # what the task functions read
_STATE = ("qpos", "qvel", "ctrl")  # what a reset writes, side by side in one row a world
_KERNELS: dict[str, object] = {}  # Warp kernels of this module, defined on first use
_MAXVAL = 1e10  # MuJoCo C's mjMAXVAL: a larger |qpos| or |qvel| is an unstable world
# A reset of at most this many worlds computes their sensors on a Data of its own this size
# (`GpuBackend._reset_on_spare`): a fleet of 100 robots a job resets a few worlds a step.
RESET_WORLDS = 64


class GraphCaptureWarning(RuntimeWarning):
    """A CUDA graph of the substeps (or of forward) could not be captured: its kernels are
    launched one by one, hundreds a step, which makes the physics several times slower.
    `GpuBackend.capture_failures` holds why."""


class PhysicsOverflowWarning(RuntimeWarning):
    """A world needed more contacts or constraint rows than its buffers hold: MuJoCo Warp
    dropped them that step, so its physics was wrong. Raise the task's `nconmax` / `njmax`
    (its default_config) and rerun."""


def warp_available() -> bool:
    """Whether warp-lang and mujoco-warp are installed (without importing them)."""
    from importlib.util import find_spec

    return find_spec("warp") is not None and find_spec("mujoco_warp") is not None


def _mirror_kernel(wp):
    """The Warp kernel that writes each world's qpos, qvel, ctrl, sensordata (float32) and
    overflow flags (int32 bits, exact in float32) into one row of a (N, width) float32
    array, so that what the host mirrors reaches it in one device-to-host copy a step
    instead of five (each one a wait for the device)."""
    if "mirror" not in _KERNELS:
        @wp.kernel
        def gather_mirrors(qpos: wp.array2d(dtype=wp.float32),
                           qvel: wp.array2d(dtype=wp.float32),
                           ctrl: wp.array2d(dtype=wp.float32),
                           sensordata: wp.array2d(dtype=wp.float32),
                           overflow: wp.array(dtype=wp.int32),
                           out: wp.array2d(dtype=wp.float32)):
            w = wp.tid()
            at_qvel = qpos.shape[1]
            at_ctrl = at_qvel + qvel.shape[1]
            at_sensors = at_ctrl + ctrl.shape[1]
            at_flags = at_sensors + sensordata.shape[1]
            for i in range(qpos.shape[1]):
                out[w, i] = qpos[w, i]
            for i in range(qvel.shape[1]):
                out[w, at_qvel + i] = qvel[w, i]
            for i in range(ctrl.shape[1]):
                out[w, at_ctrl + i] = ctrl[w, i]
            for i in range(sensordata.shape[1]):
                out[w, at_sensors + i] = sensordata[w, i]
            out[w, at_flags] = wp.float32(overflow[w])

        _KERNELS["mirror"] = gather_mirrors
    return _KERNELS["mirror"]


def _scatter_kernel(wp):
    """The Warp kernel that writes reset worlds' drawn states into the Data: row r of
    `rows` (k, nq + nv + nu) float32, the world's qpos, qvel and ctrl side by side, goes to
    world ids[r], so that a reset sends its k rows to the device in one copy instead of
    all N worlds' qpos, qvel and ctrl in three."""
    if "scatter" not in _KERNELS:
        @wp.kernel
        def scatter_states(ids: wp.array(dtype=wp.int32),
                           rows: wp.array2d(dtype=wp.float32),
                           qpos: wp.array2d(dtype=wp.float32),
                           qvel: wp.array2d(dtype=wp.float32),
                           ctrl: wp.array2d(dtype=wp.float32)):
            r = wp.tid()
            w = ids[r]
            at_qvel = qpos.shape[1]
            at_ctrl = at_qvel + qvel.shape[1]
            for i in range(qpos.shape[1]):
                qpos[w, i] = rows[r, i]
            for i in range(qvel.shape[1]):
                qvel[w, i] = rows[r, at_qvel + i]
            for i in range(ctrl.shape[1]):
                ctrl[w, i] = rows[r, at_ctrl + i]

        _KERNELS["scatter"] = scatter_states
    return _KERNELS["scatter"]


class GpuBackend:
    """MuJoCo Warp: `physics()` host copies, `step(ctrl, nstep)`, `reset(ids, state)`.

    n: worlds; device: a Warp device ("cuda", "cuda:1", "cpu"; None: CUDA if present).
    nconmax: contacts per world (pooled over the worlds: one world may take more while
    others take fewer); njmax: constraint rows per world (a hard cap). None: MuJoCo Warp's
    heuristic for the model; tasks set them from measured maxima (their default_config).
    cuda_graphs: on CUDA, replay the substeps, forwards and resets from CUDA graphs (the
    default); False launches their kernels one by one, as on Warp's CPU device.
    Overflow is never silent: after every step the per-world overflow flags are read; a
    flagged step warns (`PhysicsOverflowWarning`, once per kind) and is counted in
    `overflow_steps` {kind: world-steps}.
    Instability is never silent either: MuJoCo Warp does not check for it, so after every
    step a world whose qpos or qvel is NaN, infinite or huge is reset here to the model's
    defaults, as MuJoCo C does itself, and `unstable()` names it.
    """

    def __init__(self, model: mujoco.MjModel, n: int, device: str | None = None,
                 nconmax: int | None = None, njmax: int | None = None,
                 reset_worlds: int = RESET_WORLDS) -> None:
        if n < 1:
            raise ValueError(f"n (worlds) must be >= 1, got {n}")
        if not warp_available():
            raise ImportError("the gpu backend needs MuJoCo Warp: pip install -e '.[gpu]'")
        import mujoco_warp as mjw
        import warp as wp

        wp.config.quiet = True
        self._wp, self._mjw = wp, mjw
        self.n = int(n)
        self.device = device or ("cuda" if wp.is_cuda_available() else "cpu")
        with wp.ScopedDevice(self.device):
            self._m = mjw.put_model(model)
            # Our models cap the solver's iterations on purpose (tasks' default_config, tuned
            # for speed): hitting the cap is expected, not a warning. Buffer overflows still
            # warn.
            self._m.opt.warn_overflow &= ~int(mjw.OverflowType.ITERATIONS) & ~int(
                mjw.OverflowType.LS_ITERATIONS)
            self._d = mjw.make_data(model, nworld=self.n, nconmax=nconmax, njmax=njmax)
            self._reset_mask = wp.zeros(self.n, dtype=bool)
            # A reset's worlds and their drawn qpos | qvel | ctrl rows (`_scatter_kernel`).
            state_width = sum(getattr(self._d, name).shape[1] for name in _STATE)
            self._reset_ids = wp.empty(self.n, dtype=wp.int32)
            self._reset_rows = wp.empty((self.n, state_width), dtype=wp.float32)
        # Buffer overflows (dropped contacts or rows); the iteration caps are not ones.
        self._overflow_bits = int(mjw.OverflowType.ALL) & ~int(
            mjw.OverflowType.ITERATIONS) & ~int(mjw.OverflowType.LS_ITERATIONS)
        self.overflow_steps: dict[str, int] = {}
        self._graphs: dict[int | str, object | None] = {}
        # False: the same kernels in the same order, launched one by one (so that each
        # kernel's device time can be measured: `fleetpipe bench physics --kernels`).
        self.cuda_graphs = True
        self.capture_failures: dict[str, str] = {}  # graph name -> why its capture failed
        self._host: dict[str, np.ndarray] = {}
        # The mirrors' columns in one (N, width) staging row per world (`_mirror_kernel`).
        widths = [getattr(self._d, name).shape[1] for name in _MIRRORED]
        self._columns = np.concatenate([[0], np.cumsum(widths)]).astype(np.int64)
        with wp.ScopedDevice(self.device):
            self._staging = wp.empty((self.n, int(self._columns[-1]) + 1), dtype=wp.float32)
        self._overflow_flags = np.zeros(self.n, dtype=np.int64)
        self._qpos0 = np.array(model.qpos0, dtype=np.float64)
        self._unstable = np.zeros(self.n, dtype=bool)
        # Resets of at most `reset_worlds` worlds compute their sensors on a Data of that
        # many worlds (`_reset_on_spare`), made on first use; 0: always on all N worlds.
        self.reset_worlds = max(0, min(int(reset_worlds), self.n - 1))
        self._model, self._sizes = model, {"nconmax": nconmax, "njmax": njmax}
        self._spare: dict[str, object] | None = None
        with wp.ScopedDevice(self.device):
            mjw.forward(self._m, self._d)
        self._pull()

    # --- host mirrors ---------------------------------------------------------------------
    def _pull(self) -> None:
        """Copy what the task functions read into the host float64 mirrors (allocated once),
        and the worlds' overflow flags into `_overflow_flags`: one gather on the device, one
        copy to the host."""
        wp, d = self._wp, self._d
        with wp.ScopedDevice(self.device):
            wp.launch(_mirror_kernel(wp), dim=self.n,
                      inputs=[d.qpos, d.qvel, d.ctrl, d.sensordata, d.overflow],
                      outputs=[self._staging])
            rows = self._staging.numpy()
        for name, lo, hi in zip(_MIRRORED, self._columns[:-1], self._columns[1:], strict=True):
            if name not in self._host:
                self._host[name] = np.empty((self.n, int(hi - lo)), dtype=np.float64)
            np.copyto(self._host[name], rows[:, lo:hi])
        self._overflow_flags[:] = rows[:, -1]

    def physics(self) -> Physics:
        """Current qpos (N,nq), qvel (N,nv), ctrl (N,nu), sensordata (N,ns): host copies of
        the device state after the last step or reset (read-only by convention)."""
        h = self._host
        return Physics(h["qpos"], h["qvel"], h["ctrl"], h["sensordata"])

    # --- stepping -------------------------------------------------------------------------
    def _substeps(self, nstep: int) -> None:
        for _ in range(nstep):
            self._mjw.step(self._m, self._d)

    # MuJoCo Warp's execution options that change how it computes, not the model's physics
    # (the solver's budget and tolerances are the task's, in its MjModel).
    EXECUTION_OPTIONS = ("graph_conditional", "broadphase")

    def set_execution_options(self, **options: object) -> None:
        """Set MuJoCo Warp execution options: `graph_conditional` (bool: the solver's loops
        stop early inside the CUDA graph) and `broadphase` (a BroadphaseType name: "NXN",
        "SAP_TILE", "SAP_SEGMENTED"). The graphs captured so far hold the old options: they
        are dropped and captured again on next use. ValueError for another name or a bad
        value, before anything changes."""
        for name, value in options.items():
            if name not in self.EXECUTION_OPTIONS:
                raise ValueError(f"{name!r} is not a MuJoCo Warp execution option; valid: "
                                 f"{', '.join(self.EXECUTION_OPTIONS)}")
            kinds = [k.name for k in self._mjw.BroadphaseType]
            if name == "broadphase" and value not in kinds:
                raise ValueError(f"broadphase {value!r} is not one of {', '.join(kinds)}")
        self._graphs = {}
        for name, value in options.items():
            value = (self._mjw.BroadphaseType[value] if name == "broadphase"
                     else bool(value))
            setattr(self._m.opt, name, value)

    def _graph(self, nstep: int) -> object | None:
        """The CUDA graph of `nstep` substeps, captured on first use; None (launch the
        kernels one by one) if this Warp / MuJoCo Warp cannot capture them."""
        if nstep not in self._graphs:
            self._graphs[nstep] = self._capture(f"{nstep} substeps",
                                                lambda: self._substeps(nstep))
        return self._graphs[nstep]

    def _capture(self, name: str, launch) -> object | None:
        """A CUDA graph of what `launch()` runs; None, with a `GraphCaptureWarning` (once per
        graph) and the reason in `capture_failures`, if capturing fails."""
        try:
            with self._wp.ScopedCapture() as capture:
                launch()
            return capture.graph
        except Exception as e:  # noqa: BLE001 - any capture failure: run uncaptured
            why = f"{type(e).__name__}: {e}"
            self.capture_failures[name] = why
            warnings.warn(f"MuJoCo Warp: no CUDA graph of {name} ({why}); its kernels run "
                          "uncaptured, which is slower", GraphCaptureWarning, stacklevel=3)
            return None

    def _forward(self) -> None:
        """mjw.forward of every world; on CUDA replayed from a graph (uncaptured, forward is
        hundreds of kernel launches: a fixed cost per reset that dominated the step of large
        fleets)."""
        self._run_captured("forward", lambda: self._mjw.forward(self._m, self._d))

    def _run_captured(self, name: str, launch) -> None:
        """Run what `launch()` launches; on CUDA from the CUDA graph `name`, captured on the
        second use (the first, uncaptured, loads the kernels' modules) and replayed after.
        MuJoCo Warp defines some kernels (reset_data's) anew at every call, and hashing
        them costs milliseconds of host time a call: a replay skips that too."""
        wp = self._wp
        if not (self.cuda_graphs and wp.get_device(self.device).is_cuda):
            launch()
            return
        if name not in self._graphs:
            self._graphs[name] = False  # used once, uncaptured
            launch()
            return
        if self._graphs[name] is False:
            self._graphs[name] = self._capture(name, launch)
        graph = self._graphs[name]
        if graph is None:
            launch()
        else:
            wp.capture_launch(graph)

    def step(self, ctrl: np.ndarray, nstep: int) -> None:
        """Apply ctrl (N, nu) and advance every world by nstep physics substeps."""
        wp = self._wp
        ctrl = np.asarray(ctrl, dtype=np.float32).reshape(self.n, -1)
        nstep = int(nstep)
        with wp.ScopedDevice(self.device):
            self._d.ctrl.assign(ctrl)
            graph = (self._graph(nstep)
                     if self.cuda_graphs and wp.get_device(self.device).is_cuda else None)
            if graph is not None:
                wp.capture_launch(graph)
            else:
                self._substeps(nstep)
        self._pull()
        self._check_overflow()
        h = self._host
        self._unstable = ~((np.abs(h["qpos"]) < _MAXVAL).all(axis=1)
                           & (np.abs(h["qvel"]) < _MAXVAL).all(axis=1))
        if self._unstable.any():  # MuJoCo C's own remedy: the model's defaults
            self._reset_to_defaults(np.flatnonzero(self._unstable))

    def _reset_to_defaults(self, ids: np.ndarray) -> None:
        """Reset blown-up worlds `ids` to qpos0, zero qvel and ctrl (what mj_resetData gives
        MuJoCo C's unstable worlds)."""
        h, k = self._host, ids.size
        sensors_before = h["sensordata"].copy()
        self._reset(ids, ResetState(np.tile(self._qpos0, (k, 1)),
                                    np.zeros((k, h["qvel"].shape[1])),
                                    np.zeros((k, h["ctrl"].shape[1]))), spare=False)
        # The first forward still reads the world's stale constraint rows (NaN) and leaves
        # NaN in its constraint forces and sensors; a second one starts from finite rows.
        # Forward leaves every world's state and warmstart as they are.
        with self._wp.ScopedDevice(self.device):
            self._forward()
        self._pull()
        keep = np.ones(self.n, dtype=bool)
        keep[ids] = False
        h["sensordata"][keep] = sensors_before[keep]

    def unstable(self) -> np.ndarray:
        """(N,) bool: the worlds that blew up in the last step (reset to the model's
        defaults)."""
        return self._unstable

    def _check_overflow(self) -> None:
        """Count and report worlds whose buffers overflowed since the last check."""
        if self._count_overflow(self._overflow_flags):  # as `_pull` read them
            with self._wp.ScopedDevice(self.device):
                self._d.overflow.zero_()

    def _count_overflow(self, flags: np.ndarray) -> bool:
        """Count the buffer overflows in per-world `flags` (MuJoCo Warp's overflow bits) in
        `overflow_steps`, warning once per kind; whether there were any."""
        flags = flags & self._overflow_bits
        if not flags.any():
            return False
        for kind in self._mjw.OverflowType:
            if kind.value & self._overflow_bits and kind.value.bit_count() == 1:
                hit = int(((flags & kind.value) != 0).sum())
                if hit:
                    name = kind.name.lower()
                    if name not in self.overflow_steps:
                        warnings.warn(
                            f"MuJoCo Warp {name} overflow in {hit} of {self.n} worlds "
                            f"(nconmax {self._d.naconmax // self.n}, njmax {self._d.njmax}):"
                            f" raise the task's nconmax/njmax", PhysicsOverflowWarning,
                            stacklevel=3)
                    self.overflow_steps[name] = self.overflow_steps.get(name, 0) + hit
        return True

    def get_state(self) -> dict[str, np.ndarray]:
        """Every world's qpos, qvel, ctrl (host copies), for checkpoints. The solver's
        warmstart is not included: a restored run continues to solver tolerance, not bit
        for bit (the CPU backend restores exactly)."""
        return {k: self._host[k].copy() for k in _STATE}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore what `get_state` returned (every world reset into it)."""
        self.reset(np.arange(self.n), ResetState(np.asarray(state["qpos"]),
                                                 np.asarray(state["qvel"]),
                                                 np.asarray(state["ctrl"])))

    def set_ctrl(self, ids: np.ndarray, ctrl: np.ndarray) -> None:
        """Overwrite the ctrl rows of worlds `ids` (k,) with `ctrl` (k, nu), state otherwise
        untouched (a task's new goal riding in inert actuators' ctrl)."""
        ids = np.asarray(ids, dtype=np.int64)
        if not ids.size:
            return
        self._host["ctrl"][ids] = np.asarray(ctrl, dtype=np.float32)  # as the device holds it
        with self._wp.ScopedDevice(self.device):
            self._d.ctrl.assign(self._host["ctrl"].astype(np.float32))

    def reset(self, ids: np.ndarray, state: ResetState) -> None:
        """Put distinct worlds `ids` (k,) into `state` (k rows each): model defaults (zero
        warmstart, time, activations), the drawn qpos/qvel/ctrl, then forward for their
        sensors; the other worlds' state and observations are left as they were. Up to `reset_worlds`
        worlds: the forward on a spare Data (`_reset_on_spare`), which also leaves the other
        worlds' next steps exactly as without the reset; more: a forward on all N."""
        self._reset(ids, state, spare=True)

    def _reset(self, ids: np.ndarray, state: ResetState, spare: bool) -> None:
        """`reset`; `spare`: where at most `reset_worlds` worlds reset, their forward runs
        on the spare Data (`_reset_on_spare`) instead of on all N worlds."""
        ids = np.asarray(ids, dtype=np.int64)
        if not ids.size:
            return
        wp, mjw, d = self._wp, self._mjw, self._d
        mask = np.zeros(self.n, dtype=bool)
        mask[ids] = True
        on_spare = spare and ids.size <= self.reset_worlds
        sensors_before = None if on_spare else self._host["sensordata"].copy()
        with wp.ScopedDevice(self.device):
            self._reset_mask.assign(mask)
            self._run_captured("masked reset",
                               lambda: mjw.reset_data(self._m, d, reset=self._reset_mask))
            # The drawn rows into the host mirrors, and to the device in one copy of k rows
            # (`_scatter_kernel`); the other worlds' state is left as it is.
            for name in _STATE:
                self._host[name][ids] = getattr(state, name)
            rows = np.concatenate([self._host[name][ids] for name in _STATE],
                                  axis=1).astype(np.float32)
            k = ids.size
            self._reset_ids[:k].assign(ids.astype(np.int32))
            self._reset_rows[:k].assign(rows)
            wp.launch(_scatter_kernel(wp), dim=k,
                      inputs=[self._reset_ids, self._reset_rows, d.qpos, d.qvel, d.ctrl])
            if on_spare:
                self._reset_on_spare(ids, rows)
                return
            # forward recomputes every world's sensors at its current state (and the other
            # derived quantities: on ball_balance the other worlds' next steps move with
            # them, docs/benchmarks.md, which the spare Data avoids)
            self._forward()
        self._pull()
        keep = ~mask
        self._host["sensordata"][keep] = sensors_before[keep]

    def _reset_on_spare(self, ids: np.ndarray, rows: np.ndarray) -> None:
        """The sensors of just-reset worlds `ids` (their state already written to the host
        mirrors and the device; `rows` (k, width) float32 as `_scatter_kernel` reads them)
        from a forward on a spare Data of `reset_worlds` worlds: the worlds' rows copied in,
        model defaults elsewhere, then forward, in one CUDA graph, and one copy back. A
        forward on all N worlds costs nearly a substep of all of them, and some world
        resets at almost every step of a fleet.

        The N worlds' own forward is not needed: a step computes everything it uses from
        the state (qpos, qvel, ctrl, activations, warmstart, time), which reset_data and the
        writes above have set. MuJoCo Warp's arithmetic is per world, so the sensors are
        the ones a forward on all N worlds gives (tests/test_backend_gpu.py)."""
        wp, mjw = self._wp, self._mjw
        spare, k = self._spare_data(), ids.size
        host = spare["host"]
        host[:k] = rows
        host[k:] = spare["defaults"][k:]
        spare["in"].assign(host)

        def launch() -> None:
            data = spare["data"]
            mjw.reset_data(self._m, data)
            wp.launch(_scatter_kernel(wp), dim=self.reset_worlds,
                      inputs=[spare["ids"], spare["in"], data.qpos, data.qvel, data.ctrl])
            mjw.forward(self._m, data)
            wp.launch(_mirror_kernel(wp), dim=self.reset_worlds,
                      inputs=[data.qpos, data.qvel, data.ctrl, data.sensordata, data.overflow],
                      outputs=[spare["staging"]])

        self._run_captured("spare forward", launch)
        # What `_pull` would read for these worlds after a forward on all N (the state as
        # the device holds it, in float32, and the sensors).
        pulled = spare["staging"].numpy()[:k]
        for name, lo, hi in zip(_MIRRORED, self._columns[:-1], self._columns[1:], strict=True):
            self._host[name][ids] = pulled[:, lo:hi]
        self._count_overflow(pulled[:, -1].astype(np.int64))

    def _spare_data(self) -> dict[str, object]:
        """The spare Data of `reset_worlds` worlds and its buffers, made on first use (and
        again, with its graph, where `reset_worlds` changed since)."""
        if self._spare is not None and self._spare["worlds"] != self.reset_worlds:
            self._spare = None
            self._graphs.pop("spare forward", None)
        if self._spare is None:
            wp, mjw, c = self._wp, self._mjw, self.reset_worlds
            with wp.ScopedDevice(self.device):
                data = mjw.make_data(self._model, nworld=c, **self._sizes)
                mjw.reset_data(self._m, data)
                # its worlds' rows as `_scatter_kernel` reads them: the model's defaults
                defaults = np.concatenate([getattr(data, name).numpy() for name in _STATE],
                                          axis=1)
                self._spare = {
                    "worlds": c, "data": data, "defaults": defaults, "host": defaults.copy(),
                    "in": wp.empty(defaults.shape, dtype=wp.float32),
                    "ids": wp.array(np.arange(c, dtype=np.int32), dtype=wp.int32),
                    "staging": wp.empty((c, int(self._columns[-1]) + 1), dtype=wp.float32),
                }
        return self._spare
