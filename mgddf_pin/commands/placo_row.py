"""PlaCo's row of ``mgddf bench``: find PlaCo's Python, set it up, run the worker, score it.

PlaCo 0.10.2 pins ``pin==3.8.0`` and cannot share an environment with ``mgddf_pin``
(Pinocchio 4), so it runs in its own virtual environment, in a child process:
``mgddf_pin.commands.placo_worker`` (by file path, standard library + numpy + placo only) gets the
task in an ``.npz`` file, runs and times it, and returns the arm joint trajectory; the metrics are
computed here, with our code and the definitions the Pink rows use: URDF-limit excess
(:func:`~mgddf_pin.io.record.excess`, [deg]), tracking error (our
:meth:`~mgddf_pin.model.robot.DualArm.hand_positions` against the path, max norm [m]) and the
hands' orientation drift [deg].

PlaCo's Python is, in this order: ``mgddf bench --placo-python PATH``, the environment
variable ``MGDDF_PLACO_PYTHON``, the virtual environment ``mgddf bench --placo-setup`` makes
(``~/.cache/mgddf_pin/placo-0.10.2/bin/python``). With none, the bench skips the row.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from ..exceptions import PlacoError
from ..io.record import peer_scores

if TYPE_CHECKING:
    from .bench import Setup

PLACO_VERSION = "0.10.2"
ENV_VAR = "MGDDF_PLACO_PYTHON"
WORKER = Path(__file__).resolve().with_name("placo_worker.py")
SETUP_HINT = ("run mgddf bench --placo-setup (it makes a venv in ~/.cache/mgddf_pin) or give "
              f"--placo-python PATH / {ENV_VAR}")
_READY = ".mgddf-placo-ok"  # written into the cached venv once placo imports in it
FRAME_TOL_M = 1e-9          # PlaCo's and our hand positions at the start must agree to this


def cache_dir() -> Path:
    """The virtual environment ``mgddf bench --placo-setup`` makes."""
    return Path.home() / ".cache" / "mgddf_pin" / f"placo-{PLACO_VERSION}"


def _check_python(path: str, origin: str) -> str:
    p = Path(path).expanduser()
    if not p.is_file() or not os.access(p, os.X_OK):
        raise PlacoError(f"{origin} {path!r} is not an executable file: give the python of an "
                         f"environment with placo=={PLACO_VERSION} (mgddf bench --placo-setup "
                         f"makes one)")
    return str(p)


def find_placo_python(explicit: str | None = None) -> str | None:
    """PlaCo's Python: ``explicit`` (``--placo-python``), else ``$MGDDF_PLACO_PYTHON``, else the
    cached venv when it was set up; None when there is none. A given path that is not an
    executable file raises :class:`.PlacoError`."""
    if explicit is not None:
        return _check_python(explicit, "--placo-python")
    env = os.environ.get(ENV_VAR)
    if env:
        return _check_python(env, ENV_VAR)
    cached = cache_dir()
    python = cached / "bin" / "python"
    if (cached / _READY).is_file() and python.is_file():
        return str(python)
    return None


def _last_line(text: str | None) -> str:
    lines = [ln.strip() for ln in (text or "").splitlines() if ln.strip()]
    return lines[-1] if lines else "(no message)"


def setup_placo(target: Path | None = None, log: TextIO | None = sys.stderr,
                timeout: float = 900.0) -> Path:
    """Create a virtual environment with ``placo==0.10.2`` and numpy (``<this python> -m venv``
    then ``pip install``) at ``target`` (default :func:`cache_dir`); return its python.

    Nothing is done when it is there already. One line of progress on ``log``; a failure
    removes the half-made environment and raises :class:`.PlacoError` with pip's last line.
    ``timeout`` [s] per command.
    """
    target = Path(target) if target is not None else cache_dir()
    python = target / "bin" / "python"
    if (target / _READY).is_file() and python.is_file():
        return python
    if log is not None:
        print(f"mgddf bench: installing placo=={PLACO_VERSION} and numpy into {target} "
              f"(python -m venv + pip install, about 15 s)", file=log, flush=True)
    if target.exists():
        shutil.rmtree(target)
    steps = [[sys.executable, "-m", "venv", str(target)],
             [str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check",
              f"placo=={PLACO_VERSION}", "numpy"],
             [str(python), "-c", "import placo"]]
    for cmd in steps:
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        except (OSError, subprocess.TimeoutExpired) as exc:
            shutil.rmtree(target, ignore_errors=True)
            raise PlacoError(f"setting up PlaCo in {target} failed: {' '.join(cmd[:4])}: "
                             f"{exc}") from exc
        if res.returncode != 0:
            shutil.rmtree(target, ignore_errors=True)
            raise PlacoError(f"setting up PlaCo in {target} failed: {' '.join(cmd[:4])}: "
                             f"{_last_line(res.stderr or res.stdout)}")
    (target / _READY).write_text(f"placo=={PLACO_VERSION}\n")
    return python


def worker_input(setup: Setup, rounds: int) -> dict[str, np.ndarray]:
    """The ``IN.npz`` arrays of ``mgddf_pin.commands.placo_worker`` for ``setup``'s task."""
    robot = setup.robot
    fm = robot.full_model
    arm = list(robot.joint_names)
    masked, start_names, start = [], list(arm), [float(v) for v in setup.q0]
    qref = robot.reference_configuration
    for j in range(1, fm.njoints):
        name, joint = fm.names[j], fm.joints[j]
        if name in arm or joint.nv == 0 or joint.shortname() == "JointModelMimic":
            continue
        if joint.nv != 1:
            raise PlacoError(f"joint {name!r} has {joint.nv} degrees of freedom: the PlaCo row "
                             f"handles 1-DOF joints only")
        i = joint.idx_q
        value = qref[i] if joint.nq == 1 else np.arctan2(qref[i + 1], qref[i])
        masked.append(name)
        start_names.append(name)
        start.append(float(value))
    K = int(round(setup.duration / setup.dt))
    p_des, _ = setup.path.sample(np.arange(K + 1) * setup.dt)
    return {"urdf": np.array(str(Path(robot.urdf_path).resolve())),
            "arm_joints": np.array(arm), "masked": np.array(masked, dtype=str),
            "joint_names": np.array(start_names), "joint_start": np.array(start),
            "left_frame": np.array(robot.left_frame), "right_frame": np.array(robot.right_frame),
            "p_des": p_des, "dt": np.float64(setup.dt),
            "qd_max": np.asarray(robot.qd_max, float), "rounds": np.int64(rounds)}


def run_worker(python: str, inp: dict[str, np.ndarray], timeout: float) -> dict[str, Any]:
    """Run ``mgddf_pin.commands.placo_worker`` with ``python`` on ``inp``; its ``OUT.npz``
    arrays.

    ``timeout`` [s]. A worker that fails or times out raises :class:`.PlacoError` with the last
    line it wrote on stderr.
    """
    with tempfile.TemporaryDirectory(prefix="mgddf-placo-") as tmp:
        fin, fout = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(fin, **inp)
        try:
            res = subprocess.run([python, str(WORKER), str(fin), str(fout)],
                                 capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            raise PlacoError(f"the PlaCo worker ({python}) did not finish in {timeout:g} s"
                             ) from exc
        except OSError as exc:
            raise PlacoError(f"cannot run PlaCo's python {python!r}: {exc}") from exc
        if res.returncode != 0 or not fout.is_file():
            raise PlacoError(f"the PlaCo worker ({python}) failed (exit {res.returncode}): "
                             f"{_last_line(res.stderr)}")
        with np.load(fout) as f:
            return {k: f[k] for k in f.files}


def hand_poses(robot: Any, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Our hand positions (K+1, 2, 3) [m] and rotations (K+1, 2, 3, 3) along ``q`` (K+1, n)."""
    P = np.empty((len(q), 2, 3))
    R = np.empty((len(q), 2, 3, 3))
    lid, rid = robot.left_frame_id, robot.right_frame_id
    for k, qk in enumerate(q):
        P[k] = robot.hand_positions(qk)  # runs framesForwardKinematics: data.oMf is at qk
        R[k] = robot.data.oMf[lid].rotation, robot.data.oMf[rid].rotation
    return P, R


def run_placo(setup: Setup, python: str, rounds: int = 1,
              timeout: float | None = None) -> dict[str, Any]:
    """``rounds`` runs of ``setup``'s task with PlaCo (one worker process) and their metrics.

    Returns ``step_ns`` (rounds, K) [ns], ``q`` (K+1, n) of the last round [rad],
    ``limit_excess_deg`` [deg], ``tracking_error_m`` [m] (max over the run of
    ``|p(q_k) - p_des(t_k)|`` with our kinematics), ``orientation_error_deg`` (the hands'
    rotation from their start [deg]), ``failures`` (steps where PlaCo raised, worst round),
    ``max_speed_ratio`` (largest ``|q_k+1 - q_k| / (dt qd_max)``: 1 where the velocity limits
    bind), ``hand_moved_m`` (the hands' largest distance from their start [m]),
    ``world_frame_error_m`` (PlaCo's hands against ours at ``q0`` [m]), ``position_limit_diff``
    (PlaCo's URDF limits against ours [rad]), ``base_moved_m`` [m] and ``masked_moved``
    [rad] (the floating base's and the torso's and head's motion), ``version``, ``pin_version``,
    ``wall_s`` (the worker's wall time [s], process start included).

    Raises :class:`.PlacoError` if the worker fails, if PlaCo's world frame differs from ours
    (by more than 1e-9 m at ``q0``) or if its velocity limits are not our ``qd_max``.
    """
    robot = setup.robot
    inp = worker_input(setup, rounds)
    K = inp["p_des"].shape[0] - 1
    if timeout is None:
        timeout = 120.0 + 1e-3 * K * rounds  # start-up, then 1 ms per step at worst
    t0 = time.perf_counter()
    out = run_worker(python, inp, timeout)
    wall = time.perf_counter() - t0
    q = np.asarray(out["q"], float)
    if q.shape != (K + 1, robot.n) or out["step_ns"].shape != (rounds, K):
        raise PlacoError(f"the PlaCo worker returned q of shape {q.shape} and step_ns of shape "
                         f"{out['step_ns'].shape}; expected ({K + 1}, {robot.n}), ({rounds}, {K})")
    frame_err = float(np.linalg.norm(out["hands_q0"] - robot.hand_positions(setup.q0),
                                     axis=-1).max())
    if not frame_err <= FRAME_TOL_M:
        raise PlacoError(f"PlaCo's hand positions at the start differ from ours by "
                         f"{frame_err:.3g} m: its world frame (floating base) is not ours")
    if not np.allclose(out["qd_max_used"], robot.qd_max, rtol=1e-12, atol=0.0):
        raise PlacoError(f"PlaCo's velocity limits {out['qd_max_used']} are not ours "
                         f"{robot.qd_max} [rad/s]")
    finite = np.isfinite(robot.q_min) & np.isfinite(robot.q_max)
    lim_diff = float(max(np.abs(out["q_min_used"] - robot.q_min)[finite].max(initial=0.0),
                         np.abs(out["q_max_used"] - robot.q_max)[finite].max(initial=0.0)))
    P, R = hand_poses(robot, q)
    speed = np.abs(np.diff(q, axis=0)) / (setup.dt * robot.qd_max)
    return {"step_ns": np.asarray(out["step_ns"], np.int64), "q": q,
            **peer_scores(robot, q, P, inp["p_des"], R),
            "failures": int(out["failures"].max(initial=0)),
            "max_speed_ratio": float(speed.max(initial=0.0)),
            "hand_moved_m": float(np.linalg.norm(P - P[:1], axis=-1).max()),
            "world_frame_error_m": frame_err, "position_limit_diff": lim_diff,
            "base_moved_m": float(out["base_moved_m"]),
            "masked_moved": float(out["masked_moved"]),
            "version": str(out["placo_version"]), "pin_version": str(out["pin_version"]),
            "wall_s": wall}
