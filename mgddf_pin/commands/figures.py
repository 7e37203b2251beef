"""PNG figures of ``mgddf compare`` (matplotlib, Agg backend; imported only when asked for).

* :func:`group_figure`: joints 6, 7, 13, 14 over time against the moving limits of each method
  (the paper's Figs. 6-10): GDDF band Theta_set(t) of eq. (18) in black ("limit"), a method's
  margined limits L(t) in green ("limit with margin"), the joint angle in blue; the worst band
  excess is marked in red, with a zoomed inset.
* :func:`adjustment_figure`: the paper's Fig. 5, MGDDF's margined limits of joint 7 without and
  with the hold at the goal (section V.A).
* :func:`ball_catch_figure`: the paper's Fig. 11, desired vs actual hand paths in 3-D and the 14
  joint angles over time with their limits.
* :func:`torso_figure`: Talos's forward reach (``robots/talos_reach.toml``), its torso joints
  against their bands and the tracking error with and without the torso (issue 29).

Angles are plotted in degrees, times in s, positions in m.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..io import humanoid
from ..loops.planner import PlannerConfig
from ..maths.bounds import gesture_band, margined_band

if TYPE_CHECKING:
    from .study import RunResult

LIMIT = "black"  # the paper: joint limit in black
MARGIN = "#1a9641"  # the paper: limit with margin in green
JOINT = "#2166ac"
EXCESS = "#d7191c"
URDF = "0.6"
TITLES = {"gddf": "GDDF (without margin)", "mgddf": "MGDDF (paper's margin)",
          "mgddf-safe": "MGDDF-safe (speed margin)"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _joint_panel(ax, d: dict[str, Any], j: int, method: str, legend: bool) -> None:
    """One joint (0-based j) of one run: band, method limits, joint angle, worst excess."""
    t = d["t"]
    deg = np.degrees
    ax.axhline(deg(d["q_min"][j]), color=URDF, lw=0.8, ls=":")
    ax.axhline(deg(d["q_max"][j]), color=URDF, lw=0.8, ls=":", label="URDF limit")
    ax.plot(t, deg(d["band_lower"][:, j]), color=LIMIT, lw=1.2, label="limit $\\Theta_{set}$")
    ax.plot(t, deg(d["band_upper"][:, j]), color=LIMIT, lw=1.2)
    if method != "gddf":
        ax.plot(t, deg(d["limit_lower"][:, j]), color=MARGIN, lw=1.2, label="limit with margin")
        ax.plot(t, deg(d["limit_upper"][:, j]), color=MARGIN, lw=1.2)
    ax.plot(t, deg(d["q"][:, j]), color=JOINT, lw=1.4, label="joint angle")
    exc = float(d["worst_excess_deg"][j])
    text = f"band excess {exc:.2f}°" if exc >= 5e-3 else ("band excess 0" if exc == 0 else
                                                           f"band excess {exc:.1e}°")
    ax.text(0.98, 0.95, text, transform=ax.transAxes, ha="right", va="top", fontsize=8,
            color=EXCESS if exc > 0 else "black",
            bbox={"boxstyle": "round", "fc": "white", "ec": "0.8", "alpha": 0.9})
    if exc > 0:
        tw, qw = float(d["worst_t"][j]), float(np.degrees(d["worst_q"][j]))
        ax.plot([tw], [qw], "x", color=EXCESS, ms=7, mew=2)
    if legend:
        ax.legend(loc="lower left", fontsize=7, framealpha=0.9)


def _zoom(ins, d: dict[str, Any], j: int, method: str) -> None:
    """A close-up around the worst band excess of joint j so that a 1-3 deg crossing shows."""
    exc = float(d["worst_excess_deg"][j])
    if exc <= 0:
        ins.text(0.5, 0.5, "no excess", ha="center", va="center", transform=ins.transAxes)
        return
    tw, qw = float(d["worst_t"][j]), float(np.degrees(d["worst_q"][j]))
    t, deg = d["t"], np.degrees
    half = max(0.6, 0.06 * (t[-1] - t[0]))
    sel = (t >= tw - half) & (t <= tw + half)
    ins.plot(t[sel], deg(d["band_lower"][sel, j]), color=LIMIT, lw=1)
    ins.plot(t[sel], deg(d["band_upper"][sel, j]), color=LIMIT, lw=1)
    if method != "gddf":
        ins.plot(t[sel], deg(d["limit_lower"][sel, j]), color=MARGIN, lw=1)
        ins.plot(t[sel], deg(d["limit_upper"][sel, j]), color=MARGIN, lw=1)
    ins.plot(t[sel], deg(d["q"][sel, j]), color=JOINT, lw=1.2)
    ins.plot([tw], [qw], "x", color=EXCESS, ms=6, mew=2)
    span = max(3 * exc, 1.0)
    ins.set_xlim(max(tw - half, float(t[0])), min(tw + half, float(t[-1])))
    ins.set_ylim(qw - span, qw + span)
    ins.tick_params(labelsize=7)


def group_figure(results: Sequence[RunResult], path: Path,
                 joints: Sequence[int] = (6, 7, 13, 14)) -> Path:
    """Joints ``joints`` (paper numbering) of one (rho, N) group, one column per method."""
    plt = _plt()
    # one column per method, followed by a close-up column when its wrists leave the band
    cols: list[tuple[RunResult, bool]] = []
    for r in results:
        cols.append((r, False))
        if max(float(r.data["worst_excess_deg"][j - 1]) for j in joints) >= 0.05:
            cols.append((r, True))
    ratios = [0.55 if zoom else 1.0 for _, zoom in cols]
    fig, axes = plt.subplots(len(joints), len(cols), figsize=(4.2 * sum(ratios) + 0.4,
                             2.6 * len(joints)), squeeze=False,
                             gridspec_kw={"width_ratios": ratios})
    for c, (r, zoom) in enumerate(cols):
        for row, jn in enumerate(joints):
            ax = axes[row, c]
            if zoom:
                _zoom(ax, r.data, jn - 1, r.method)
            else:
                _joint_panel(ax, r.data, jn - 1, r.method, legend=False)
                if row < len(joints) - 1:
                    ax.set_xticklabels([])
            if row == 0:
                ax.set_title("close-up of the worst excess" if zoom else
                             TITLES.get(r.method, r.method), fontsize=10)
            if c == 0:
                ax.set_ylabel(f"joint {jn}\n{r.data['joint_names'][jn - 1]} [deg]", fontsize=9)
            if row == len(joints) - 1:
                ax.set_xlabel("t [s]")
    r0 = cols[0][0]
    fig.suptitle(f"Joints {', '.join(map(str, joints))} against their moving limits, "
                 f"$\\varrho$ = {r0.rho:g} s, N = {r0.N:g} (band excess: against "
                 f"$\\Theta_{{set}}(t)$, eq. 18)", fontsize=11)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=URDF, lw=0.8, ls=":", label="URDF limit"),
               Line2D([], [], color=LIMIT, lw=1.2, label="limit $\\Theta_{set}(t)$ (GDDF band)"),
               Line2D([], [], color=MARGIN, lw=1.2, label="limit with margin $L(t)$"),
               Line2D([], [], color=JOINT, lw=1.4, label="joint angle"),
               Line2D([], [], color=EXCESS, marker="x", ls="", mew=2,
                      label="worst band excess")]
    fig.legend(handles=handles, loc="lower center", ncol=5, fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def adjustment_figure(path: Path, q_min: np.ndarray, q_max: np.ndarray, duration: float,
                      kappa: float = 0.85, rho: float = 2.0, N: float = 2.0,
                      run: RunResult | None = None, joint: int = 7) -> Path:
    """Fig. 5: MGDDF's margined limits of ``joint`` (paper numbering) without / with the hold.

    q_min, q_max: URDF limits (n,) [rad]; duration [s]; run: an ``mgddf`` run of the same
    (rho, N) whose joint angle is drawn in panel (b).
    """
    plt = _plt()
    j = joint - 1
    gl, gu = humanoid.goal_band()
    t = np.linspace(0.0, duration, 1801)
    bl, bu = gesture_band(t, q_min, q_max, gl, gu, duration / N, rho)
    deg = np.degrees
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, hold, title in ((axes[0], False, "(a) without adjustment (no hold)"),
                            (axes[1], True, "(b) with adjustment (hold at the goal)")):
        ml, mu = margined_band(bl, bu, gl, gu, kappa, hold=hold)
        ax.plot(t, deg(bl[:, j]), color=LIMIT, lw=1.3, label="limit $\\Theta_{set}$")
        ax.plot(t, deg(bu[:, j]), color=LIMIT, lw=1.3)
        ax.plot(t, deg(ml[:, j]), color=MARGIN, lw=1.3, label="limit with margin (lower)")
        ax.plot(t, deg(mu[:, j]), color=MARGIN, lw=1.3, ls="--",
                label="limit with margin (upper)")
        ax.axhline(deg(gl[j]), color="0.5", lw=0.8, ls=":", label="goal")
        if not hold:
            cross = np.flatnonzero(ml[:, j] > mu[:, j])
            if cross.size:
                tc = t[cross[0]]
                ax.axvspan(tc, t[-1], color=EXCESS, alpha=0.08, lw=0)
                ax.text(tc + 0.2, deg(gl[j]) + 12, f"margined limits cross\n(t > {tc:.1f} s)",
                        fontsize=8, color=EXCESS)
        elif run is not None:
            ax.plot(run.data["t"], deg(run.data["q"][:, j]), color=JOINT, lw=1.4,
                    label="joint angle (MGDDF run)")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("t [s]")
        ax.legend(loc="center left", fontsize=7, framealpha=0.9)
    axes[0].set_ylabel(f"joint {joint} {humanoid.JOINT_NAMES[j]} [deg]")
    fig.suptitle(f"Fig. 5: margined limits of joint {joint}, $\\kappa$ = {kappa:g}, "
                 f"$\\varrho$ = {rho:g} s, N = {N:g}", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def ball_catch_figure(run: RunResult, path: Path) -> Path:
    """Fig. 11: (a) desired vs actual hand paths in 3-D, (b) the 14 joints with their limits."""
    plt = _plt()
    d = run.data
    fig = plt.figure(figsize=(16, 8))
    grid = fig.add_gridspec(7, 4, width_ratios=[1.6, 0.12, 1, 1])
    ax3 = fig.add_subplot(grid[:, 0], projection="3d")
    for h, (name, col) in enumerate((("left hand", "#1f78b4"), ("right hand", "#e66101"))):
        pd, pa = d["p_des"][:, h], d["p_act"][:, h]
        ax3.plot(pd[:, 0], pd[:, 1], pd[:, 2], color="black", lw=3, alpha=0.35,
                 label="desired" if h == 0 else None)
        ax3.plot(pa[:, 0], pa[:, 1], pa[:, 2], color=col, lw=1.2, ls="--",
                 label=f"actual, {name}")
        ax3.scatter(*pa[0], color=col, s=25)
    pts = np.concatenate([d["p_des"].reshape(-1, 3), d["p_act"].reshape(-1, 3)])
    mid = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    half = np.maximum(0.5 * (pts.max(axis=0) - pts.min(axis=0)), 0.05) * 1.1
    for setlim, m, h in zip((ax3.set_xlim, ax3.set_ylim, ax3.set_zlim), mid, half, strict=True):
        setlim(m - h, m + h)
    ax3.set_box_aspect((0.7, 1.5, 1.0), zoom=0.95)
    ax3.view_init(elev=18, azim=-35)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.set_title("(a) hand paths: up, left, down, back", fontsize=10)
    ax3.legend(loc="upper left", fontsize=8)
    t, deg = d["t"], np.degrees
    for j in range(14):
        ax = fig.add_subplot(grid[j % 7, 2 + j // 7])
        ax.plot(t, deg(d["band_lower"][:, j]), color=LIMIT, lw=0.9)
        ax.plot(t, deg(d["band_upper"][:, j]), color=LIMIT, lw=0.9)
        if run.method != "gddf":
            ax.plot(t, deg(d["limit_lower"][:, j]), color=MARGIN, lw=0.9)
            ax.plot(t, deg(d["limit_upper"][:, j]), color=MARGIN, lw=0.9)
        ax.plot(t, deg(d["q"][:, j]), color=JOINT, lw=1.2)
        ax.set_ylabel(f"{j + 1}", rotation=0, labelpad=10, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.text(0.01, 0.93, d["joint_names"][j], transform=ax.transAxes, fontsize=7, va="top",
                bbox={"fc": "white", "ec": "none", "alpha": 0.8, "pad": 1})
        if j % 7 != 6:
            ax.set_xticklabels([])
        else:
            ax.set_xlabel("t [s]", fontsize=8)
    fig.text(0.62, 0.955, f"(b) joint angles [deg] (blue), limit $\\Theta_{{set}}$ (black), limit "
             f"with margin (green): {run.method}, $\\varrho$ = {run.rho:g} s, N = {run.N:g}",
             ha="center", fontsize=10)
    fig.subplots_adjust(left=0.02, right=0.99, top=0.93, bottom=0.06, wspace=0.25, hspace=0.25)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def acceleration_figure(path: Path, config: PlannerConfig | None = None,
                        a_max: float = 5.0) -> Path:
    """The ball catch's commanded accelerations with and without an acceleration limit.

    Two plans of the embedded humanoid's ball catch with ``config`` (default: the paper's),
    one with ``accel_max = a_max`` [rad/s^2] (``config``'s own limit if it has one); plotted:
    the largest ``|qd_k - qd_(k-1)| / dt`` over the joints at each step [rad/s^2], log scale,
    and the wrist joints' velocity [rad/s] near the start, where the commands jump.
    """
    from dataclasses import replace

    from ..io.record import accelerations
    from ..loops.planner import run_embedded

    plt = _plt()
    config = config or PlannerConfig()
    limit = config.accel_max if config.accel_max is not None else a_max
    runs = {"no limit": replace(config, accel_max=None),
            f"a_max = {limit:g} rad/s²" if not isinstance(limit, dict) else "a_max per joint":
            replace(config, accel_max=limit)}
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9, 6.5), constrained_layout=True)
    j = None
    for (label, cfg), color in zip(runs.items(), ("tab:red", "tab:blue"), strict=True):
        _robot, traj = run_embedded(cfg)
        A = np.abs(accelerations(traj))
        acc = A.max(axis=1)
        if j is None:  # the joint whose command jumps most without the limit
            j = int(np.unravel_index(A.argmax(), A.shape)[1])
        ax.semilogy(traj.t[:-1], np.maximum(acc, 1e-6), color=color, lw=0.8,
                    label=f"{label} (max {acc.max():.3g})")
        sel = traj.t[:-1] < 0.08
        ax2.step(traj.t[:-1][sel] * 1e3, traj.qd[sel, j], where="post", color=color, lw=1.2,
                 label=label)
    if not isinstance(limit, dict):
        ax.axhline(limit, color="k", ls="--", lw=0.8, label="the limit")
    ax.set(xlabel="t [s]", ylabel="max |qdd| over joints [rad/s²]",
           title="Ball catch: commanded accelerations, with and without the limit")
    ax.legend(loc="upper right")
    ax2.set(xlabel="t [ms]", ylabel=f"{traj.joint_names[j]} command [rad/s]",
            title="The first 80 ms: the command ramps instead of jumping")
    ax2.legend(loc="lower right")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def torso_figure(path: Path, task_path: str | Path | None = None) -> Path:
    """The forward reach with the torso (``robots/talos_reach.toml``): the torso joints against
    their bands, and the hands' tracking error with and without the torso.

    Two plans of the task, ``--torso auto`` and ``--torso off``. Top: each torso joint's angle
    [deg] over time [s] with its URDF limits (dotted), GDDF band ``Theta_set(t)`` (black) and
    the method's moving limits ``L(t)`` (green). Bottom: the larger of the two hands' tracking
    errors [mm] (log scale) in both runs.
    """
    import warnings

    from ..io.taskfile import load_task
    from ..loops.planner import plan_task
    from ..model.reach import ReachWarning
    from ..model.robot import ROBOTS_DIR

    plt = _plt()
    task_path = Path(task_path) if task_path is not None else ROBOTS_DIR / "talos_reach.toml"
    runs = {}
    for torso in ("auto", "off"):
        task = load_task(task_path)
        task.robot.torso = torso
        with warnings.catch_warnings():  # the locked torso's reach warning: expected here
            warnings.simplefilter("ignore", ReachWarning)
            runs[torso] = plan_task(task)
    robot, traj = runs["auto"]
    nt = robot.n_torso
    fig = plt.figure(figsize=(10, 6.5), constrained_layout=True)
    grid = fig.add_gridspec(2, max(nt, 1))
    deg, t = np.degrees, traj.t
    for k, j in enumerate(robot.torso_idx):
        ax = fig.add_subplot(grid[0, k])
        ax.axhline(deg(robot.q_min[j]), color=URDF, lw=0.8, ls=":")
        ax.axhline(deg(robot.q_max[j]), color=URDF, lw=0.8, ls=":", label="URDF limit")
        ax.plot(t, deg(traj.band_lower[:, j]), color=LIMIT, lw=1.2, label="band $\\Theta_{set}$")
        ax.plot(t, deg(traj.band_upper[:, j]), color=LIMIT, lw=1.2)
        ax.plot(t, deg(traj.limit_lower[:, j]), color=MARGIN, lw=1.2, label="moving limits L")
        ax.plot(t, deg(traj.limit_upper[:, j]), color=MARGIN, lw=1.2)
        ax.plot(t, deg(traj.q[:, j]), color=JOINT, lw=1.6, label="joint angle")
        ax.set(title=robot.joint_names[j], xlabel="t [s]", ylabel="[deg]")
        if k == 0:
            ax.legend(loc="upper right", bbox_to_anchor=(1.0, 0.93), fontsize=7, framealpha=0.9)
    ax = fig.add_subplot(grid[1, :])
    for torso, color in (("auto", JOINT), ("off", EXCESS)):
        tr = runs[torso][1]
        err = np.linalg.norm(tr.p_des - tr.p_act, axis=-1).max(axis=1) * 1e3
        label = (f"torso on (max {err.max():.3g} mm)" if torso == "auto"
                 else f"torso locked (max {err.max():.3g} mm)")
        ax.semilogy(tr.t, np.maximum(err, 1e-6), color=color, lw=1.2, label=label)
    ax.set(xlabel="t [s]", ylabel="tracking error [mm]",
           title="Both hands 46 cm forward: the arms alone stop short, the torso bends")
    ax.legend(loc="lower right")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def all_figures(results: Sequence[RunResult], out: Path,
                config: PlannerConfig | None = None, jobs: int | None = 1) -> list[Path]:
    """Every figure of the study into ``out``: one per group, Fig. 5, Fig. 11 and the
    accelerations with and without a limit (:func:`acceleration_figure`).

    jobs: processes that render figures in parallel (1: in this process; None: all cores).
    """
    config = config or PlannerConfig()
    tasks: list[tuple[Callable[..., Path], tuple]] = []
    groups: dict[tuple[float, float], list[RunResult]] = {}
    for r in results:
        groups.setdefault((r.rho, r.N), []).append(r)
    for (rho, n), rs in groups.items():
        tasks.append((group_figure, (rs, out / f"group_rho{rho:g}_N{n:g}.png")))
    if results:
        d0 = results[0].data
        duration = float(d0["t"][-1])
        # Fig. 5 at N = 2: with N = 1 (tau = T_d) the band is only half-way closed at the end
        # of the task and the margined limits never cross, so there is nothing to adjust
        fig5 = next((r for r in results if (r.rho, r.N, r.method) == (2, 2, "mgddf")), None)
        tasks.append((adjustment_figure, (out / "fig5_adjustment.png", d0["q_min"], d0["q_max"],
                                          duration, config.bounds.kappa, 2.0, 2.0, fig5)))
        paper = next((r for r in results if (r.rho, r.N, r.method) == (2, 1, "mgddf")), None)
        catch = paper or next((r for r in results if r.method == "mgddf"), results[0])
        tasks.append((ball_catch_figure, (catch, out / "fig11_ball_catch.png")))
        tasks.append((acceleration_figure, (out / "acceleration.png", config)))
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(tasks)))
    if jobs == 1:
        return [f(*a) for f, a in tasks]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(_render, tasks))


def _render(task: tuple[Callable[..., Path], tuple]) -> Path:
    f, args = task
    return f(*args)
