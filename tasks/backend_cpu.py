"""The CPU backend: N worlds of one MuJoCo model stepped in C on a thread pool.

Two engines (tests/test_tasks.py checks both against each other and "batch" against a
plain MjData loop, bit for bit):
- "batch" (default): `mujoco.batch.Batch`, which keeps each world's full integration state
  in one row of a (N, nstate) array and steps the rows on its own thread pool; controls
  and resets are written straight into the rows, so a step costs one C call.
- "rollout": `mujoco.rollout.Rollout`, a persistent thread pool that rolls the
  mjSTATE_FULLPHYSICS rows forward; the state lives in a numpy array here and is copied in
  and out of every call. Those rows hold no solver warmstart (and rollout returns none), so
  each call starts the constraint solver cold: it agrees with "batch" to solver tolerance,
  not bit for bit. Measured slower (docs/benchmarks.md, "Physics"); kept as a reference.
Neither loops over worlds in Python per substep; resets run only on the masked worlds.

Instability: when a world's qpos, qvel or qacc turns NaN, infinite or huge (> 1e10) inside
a substep, MuJoCo resets that world to the model's defaults and goes on (a bad ctrl is
zeroed). `unstable()` says which worlds that happened to in the last step: "batch" reads
each world's warning counters (mjWARN_BADQPOS/QVEL/QACC/CTRL) and clears them, "rollout"
sees the world's clock restarted or stopped. The env flags those worlds violating.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

from tasks.records import Physics, ResetState

ENGINES = ("batch", "rollout")
# The warnings MuJoCo raises when it resets (or, for ctrl, zeroes) an unstable world.
UNSTABLE_WARNINGS = tuple(int(w) for w in (
    mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADCTRL))


def default_threads() -> int:
    """Threads for physics: all cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


class BatchEngine:
    """N worlds in a `mujoco.batch.Batch` (state rows stepped on its thread pool)."""

    def __init__(self, model: mujoco.MjModel, n: int, nthread: int) -> None:
        from mujoco.batch import Batch

        self.model, self.n = model, n
        self._batch = Batch(model, nsim=n, nthread=nthread)
        # Live views of the state rows; sensordata is refreshed after every call.
        self._qpos = self._batch.bind("qpos")
        self._qvel = self._batch.bind("qvel")
        self._ctrl = self._batch.bind("ctrl")
        self._sensordata = self._batch.bind("sensordata")
        # (N, mjNWARNING, 2) live counters (lastinfo, number), kept per world by the batch.
        self._warning = self._batch.warning
        self._unstable = np.zeros(n, dtype=bool)

    def physics(self) -> Physics:
        return Physics(self._qpos, self._qvel, self._ctrl, self._sensordata)

    def step(self, ctrl: np.ndarray, nstep: int) -> None:
        self._ctrl[:] = ctrl
        self._batch.step(nstep=nstep)
        # MuJoCo's reset of an unstable world clears its counters and counts the warning
        # again, so a counter reads 1 after every blow-up: read them, then clear them.
        counts = self._warning[:, UNSTABLE_WARNINGS, 1]
        self._unstable = (counts > 0).any(axis=1)
        if self._unstable.any():
            self._warning[self._unstable, :, 1] = 0

    def unstable(self) -> np.ndarray:
        return self._unstable

    def set_ctrl(self, ids: np.ndarray, ctrl: np.ndarray) -> None:
        self._ctrl[ids] = ctrl

    def reset(self, ids: np.ndarray, state: ResetState) -> None:
        # Back to the model defaults (zero warmstart, time, act), then the drawn state;
        # forward() computes the sensors (force/torque need the constraint forces).
        self._batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        self._qpos[ids] = state.qpos
        self._qvel[ids] = state.qvel
        self._ctrl[ids] = state.ctrl
        self._batch.forward(ids)

    def get_state(self) -> dict[str, np.ndarray]:
        return {"rows": self._batch.state.copy()}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        # The rows hold the whole integration state (qpos, qvel, ctrl, solver warmstart,
        # ...), so stepping on from them is bit-identical to never having stopped. The
        # derived sensordata is an output of the next call; until then `physics()` shows
        # the restored state with the sensors of a fresh forward pass.
        self._batch.state[:] = state["rows"]
        self._batch.forward()


class RolloutEngine:
    """N worlds as (N, nstate) full-physics states advanced by a persistent Rollout pool."""

    _SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS

    def __init__(self, model: mujoco.MjModel, n: int, nthread: int) -> None:
        from mujoco.rollout import Rollout

        self.model, self.n = model, n
        self._pool = Rollout(nthread=nthread)
        self._datas = [mujoco.MjData(model) for _ in range(max(1, nthread))]
        nstate = mujoco.mj_stateSize(model, self._SPEC)
        data = self._datas[0]
        mujoco.mj_forward(model, data)
        row = np.empty(nstate)
        mujoco.mj_getState(model, data, row, self._SPEC)
        self._state = np.tile(row, (n, 1))
        self._ctrl = np.zeros((n, model.nu))
        self._sensordata = np.tile(data.sensordata, (n, 1))
        self._qadr = slice(1, 1 + model.nq)  # FULLPHYSICS row: time, qpos, qvel, ...
        self._vadr = slice(1 + model.nq, 1 + model.nq + model.nv)
        self._unstable = np.zeros(n, dtype=bool)

    def physics(self) -> Physics:
        return Physics(self._state[:, self._qadr], self._state[:, self._vadr], self._ctrl,
                       self._sensordata)

    def step(self, ctrl: np.ndarray, nstep: int) -> None:
        self._ctrl[:] = ctrl
        control = np.repeat(self._ctrl[:, None, :], nstep, axis=1)
        start = self._state[:, 0].copy()  # each world's time
        states, sensors = self._pool.rollout(self.model, self._datas, self._state, control,
                                             nstep=nstep)
        self._state = np.ascontiguousarray(states[:, -1])
        self._sensordata = np.ascontiguousarray(sensors[:, -1])
        # A world MuJoCo reset restarted its clock; one rollout stopped stands still.
        dt = self.model.opt.timestep
        self._unstable = np.abs(self._state[:, 0] - (start + nstep * dt)) > dt / 2

    def unstable(self) -> np.ndarray:
        return self._unstable

    def set_ctrl(self, ids: np.ndarray, ctrl: np.ndarray) -> None:
        self._ctrl[ids] = ctrl

    def reset(self, ids: np.ndarray, state: ResetState) -> None:
        data = self._datas[0]
        for k, i in enumerate(ids):  # resets only: never per substep
            mujoco.mj_resetData(self.model, data)
            data.qpos[:] = state.qpos[k]
            data.qvel[:] = state.qvel[k]
            data.ctrl[:] = state.ctrl[k]
            mujoco.mj_forward(self.model, data)
            mujoco.mj_getState(self.model, data, self._state[i], self._SPEC)
            self._ctrl[i] = state.ctrl[k]
            self._sensordata[i] = data.sensordata

    def get_state(self) -> dict[str, np.ndarray]:
        return {"rows": self._state.copy(), "ctrl": self._ctrl.copy(),
                "sensordata": self._sensordata.copy()}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        self._state[:] = state["rows"]
        self._ctrl[:] = state["ctrl"]
        self._sensordata[:] = state["sensordata"]


class CpuBackend:
    """MuJoCo C on the CPU: `physics()` views, `step(ctrl, nstep)`, `reset(ids, state)`,
    `set_ctrl(ids, ctrl)`.

    n: worlds; nthread: pool threads (None: all cores); engine: "batch" or "rollout".
    """

    def __init__(self, model: mujoco.MjModel, n: int, nthread: int | None = None,
                 engine: str = "batch") -> None:
        if n < 1:
            raise ValueError(f"n (worlds) must be >= 1, got {n}")
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
        nthread = default_threads() if nthread is None else int(nthread)
        if nthread < 1:
            raise ValueError(f"nthread must be >= 1, got {nthread}")
        self.n, self.nthread, self.engine = n, nthread, engine
        cls = BatchEngine if engine == "batch" else RolloutEngine
        self._engine = cls(model, n, nthread)

    def physics(self) -> Physics:
        """Current qpos (N,nq), qvel (N,nv), ctrl (N,nu), sensordata (N,ns): live views,
        read-only by convention. After a step the sensors describe the state before the
        last substep, as with mj_step."""
        return self._engine.physics()

    def step(self, ctrl: np.ndarray, nstep: int) -> None:
        """Apply ctrl (N, nu) and advance every world by nstep physics substeps."""
        self._engine.step(np.asarray(ctrl, dtype=np.float64), int(nstep))

    def unstable(self) -> np.ndarray:
        """(N,) bool: the worlds that blew up in the last step (MuJoCo reset them to the
        model's defaults, or zeroed a bad ctrl)."""
        return self._engine.unstable()

    def set_ctrl(self, ids: np.ndarray, ctrl: np.ndarray) -> None:
        """Overwrite the ctrl rows of worlds `ids` (k,) with `ctrl` (k, nu), state otherwise
        untouched (a task's new goal riding in inert actuators' ctrl)."""
        ids = np.asarray(ids, dtype=np.int64)
        if ids.size:
            self._engine.set_ctrl(ids, np.asarray(ctrl, dtype=np.float64))

    def reset(self, ids: np.ndarray, state: ResetState) -> None:
        """Put worlds `ids` (k,) into `state` (k rows each) with fresh solver warmstarts."""
        ids = np.asarray(ids, dtype=np.int64)
        if ids.size:
            self._engine.reset(ids, state)

    def get_state(self) -> dict[str, np.ndarray]:
        """Every world's full physics state as plain arrays (copies), for checkpoints."""
        return self._engine.get_state()

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore what `get_state` returned (same model, engine and number of worlds)."""
        rows = np.asarray(state["rows"])
        mine = self._engine.get_state()["rows"]
        if rows.shape != mine.shape:
            raise ValueError(f"physics state has shape {rows.shape}, this backend's "
                             f"{mine.shape} (other model, engine or number of worlds)")
        self._engine.set_state({k: np.asarray(v) for k, v in state.items()})
