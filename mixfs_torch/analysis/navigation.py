"""Figs. 4 and 5: learning curves of the 2-D navigation task (paper section 5).

    python -m mixfs_torch.analysis.navigation outputs/multirun/fig4 --out docs/fig4.png \\
        --maze docs/maze_fig4.png

Plots the mean return per episode over runs per agent with its 95% percentile-bootstrap band and
prints a Markdown table of the area under the curve (the mean return over all episodes) and the
mean return over the last episodes (the jobs' ``config.last_episodes``, or ``--last``), each with
its interval. ``--maze`` also draws, per agent, run 0's value function ``max_a Q(x, a)`` over the
area and its greedy path from the start. A curve and a row stand for a setting: an agent with
one value of each key the sweep varies (``--group-by`` names the keys; ``sweeps.settings``).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from mixfs_torch.analysis import style, sweeps

log = logging.getLogger(__name__)

MAX_PATH = 10_000  # actions; the environment truncates long before, this only guards the loop


def moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Trailing mean over up to ``n`` episodes along the last axis (shorter at the start)."""
    if n <= 1:
        return x
    c = np.cumsum(x, axis=-1)
    c[..., n:] = c[..., n:] - c[..., :-n]
    return c / np.minimum(np.arange(1, x.shape[-1] + 1), n)


def learning_curves(agents: list[sweeps.Agent], last: int) -> list[dict]:
    """Per agent: its ``agent``, ``returns [R, E]`` and the table's summaries, each
    ``(mean, lo, hi)`` over runs: ``auc`` (a run's mean return over all episodes) and ``last``
    (over its last ``last`` episodes, or all of them if it has fewer: ``last_n``)."""
    curves = []
    for agent in agents:
        returns = agent.stack("returns")
        last_n = min(last, returns.shape[1])
        curves.append({"agent": agent, "label": agent.label, "returns": returns,
                       "auc": style.mean_ci(returns.mean(axis=1)),
                       "last": style.mean_ci(returns[:, -last_n:].mean(axis=1)),
                       "last_n": last_n})
    return curves


def table(curves: list[dict], last: int) -> str:
    header = ["agent", "runs", "episodes", "AUC mean", "AUC 95% CI",
              f"last {last} mean", f"last {last} 95% CI"]
    rows = []
    for c in curves:
        r, e = c["returns"].shape
        rows.append([c["label"], str(r), str(e),
                     f"{c['auc'][0]:.4f}", f"[{c['auc'][1]:.4f}, {c['auc'][2]:.4f}]",
                     f"{c['last'][0]:.4f}"
                     + ("" if c["last_n"] == last else f" (last {c['last_n']})"),
                     f"[{c['last'][1]:.4f}, {c['last'][2]:.4f}]"])
    return style.markdown_table(header, rows, right={1, 2, 3, 5})


def draw_returns(ax, curves: list[dict], smooth: int, names: list[str] | None = None,
                 lw: float = 1.5) -> None:
    """The learning curves on ``ax``, each run smoothed over ``smooth`` episodes before the mean
    over runs, with their legend entries ``names`` (default: label and runs)."""
    names = names or [f"{c['label']} ({len(c['returns'])} runs)" for c in curves]
    for c, name in zip(curves, names, strict=True):
        e = c["returns"].shape[1]
        style.band(ax, np.arange(1, e + 1), moving_average(c["returns"], smooth),
                   c["agent"].look, name, lw=lw)
    ax.set_xlim(1, max(c["returns"].shape[1] for c in curves))
    ax.set_xlabel("episode")
    ax.grid(True, alpha=0.3)


def plot_curves(curves: list[dict], out: Path, title: str, smooth: int) -> None:
    style.use_agg()
    import matplotlib.pyplot as plt

    longest = max(len(c["label"]) for c in curves)
    ncols = min(len(curves), 3 if longest <= 18 else 2 if longest <= 34 else 1)
    legend_rows = -(-len(curves) // ncols) + (2 if smooth > 1 else 1)  # entries and title
    fig, ax = plt.subplots(figsize=(7.2, 4.3 + 0.25 * legend_rows), layout="constrained")
    draw_returns(ax, curves, smooth)
    ax.set_ylabel("return per episode")
    ax.set_title(title)
    legend_title = style.BAND_TITLE
    if smooth > 1:
        legend_title += f"\neach run a moving average over its last {smooth} episodes"
    # below the axes: a learning curve fills its panel somewhere, whatever the agents did
    fig.legend(title=legend_title, loc="outside lower center", ncols=ncols, fontsize=9,
               title_fontsize=9)
    fig.savefig(out, dpi=style.DPI)
    plt.close(fig)


# --- the maze figure -------------------------------------------------------------------------

def load_final_state(job: sweeps.Job, run: int = 0):
    """``(theta [A, K], features)`` of one run of ``job``: its Q(x, a) = theta[a] . phi(x)."""
    import torch

    from mixfs_torch.features import NGnet

    path = job.path / "final_state.pt"
    if not path.is_file():
        raise sweeps.SweepError(f"{path}: missing; the maze figure needs the agents' final state")
    state = torch.load(path, weights_only=True)
    missing = {"theta", "centres", "covariances"} - set(state)
    if missing:
        raise sweeps.SweepError(f"{path}: no {', '.join(sorted(missing))}")
    theta = state["theta"][run].to(torch.float64)  # [A, K]
    features = NGnet(state["centres"][run:run + 1].to(torch.float64),
                     state["covariances"][run:run + 1].to(torch.float64))
    return theta, features


def q_values(theta, features, x: np.ndarray) -> np.ndarray:
    """``Q(x, a)`` for states ``x [..., D]``: ``[..., A]``."""
    import torch

    xt = torch.as_tensor(np.asarray(x, dtype=np.float64)).unsqueeze(0)  # [1, ..., D]
    with torch.no_grad():
        phi = features(xt)[0]  # [..., K]
        return (phi @ theta.T).numpy()


MAZE_KEYS = ("walls", "start", "goal", "goal_radius")  # what the figure draws from ``task``


def maze_task(job: sweeps.Job) -> dict:
    """The job's task (``metrics["task"]``), which must be a maze: its walls, start, goal and
    every constant of the environment."""
    task = job.metrics.get("task")
    if not isinstance(task, dict):
        raise sweeps.SweepError(f"{job.file}: no 'task'")
    if task.get("env") != "maze2d":
        raise sweeps.SweepError(f"{job.file}: the task is {task.get('env')!r}; the maze figure "
                                "draws 'maze2d' tasks only")
    missing = [k for k in MAZE_KEYS if k not in task]
    if missing:
        raise sweeps.SweepError(f"{job.file}: the task has no {', '.join(missing)}")
    return task


def maze_env(task: dict):
    """The reference environment (``Maze2DEnv``) on a job's task (``maze_task``)."""
    try:
        from mixfs_torch.envs.maze2d import Maze2DEnv
    except ImportError as e:
        raise sweeps.SweepError("the maze figure rolls out the greedy path in "
                                "mixfs_torch.envs.maze2d.Maze2DEnv, which cannot be imported: "
                                f"{e}") from e
    return Maze2DEnv(**{k: v for k, v in task.items() if k != "env"})


def greedy_path(theta, features, maze: dict, env_factory=None) -> tuple[np.ndarray, str]:
    """Roll out ``argmax_a Q(x, a)`` from the start: positions ``[T + 1, D]`` and how it ended.

    ``env_factory(maze)`` builds the environment (default: ``maze_env``).
    """
    env = (env_factory or maze_env)(maze)
    obs, _ = env.reset(seed=0)
    path = [np.asarray(obs, dtype=np.float64)]
    terminated = truncated = False
    for _ in range(MAX_PATH):
        if terminated or truncated:
            break
        action = int(np.argmax(q_values(theta, features, path[-1])))
        obs, _, terminated, truncated, _ = env.step(action)
        path.append(np.asarray(obs, dtype=np.float64))
    env.close()
    end = path[-1]
    steps = len(path) - 1
    if np.linalg.norm(end - np.asarray(maze["goal"])) <= maze["goal_radius"]:
        how = f"reached the goal in {steps} actions"
    elif np.any(np.abs(end) > maze.get("bound", 1.0)):
        how = f"left the area after {steps} actions"
    elif truncated:
        how = f"no goal within {steps} actions"
    else:
        how = f"ended after {steps} actions"
    return np.stack(path), how


def plot_maze(curves: list[dict], out: Path, title: str, grid: int = 101,
              env_factory=None) -> None:
    """One panel per agent: run 0's ``max_a Q`` on a ``grid x grid`` map, the maze, its path."""
    style.use_agg()
    import matplotlib.patheffects as pe
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    panels = []
    for c in curves:
        job = c["agent"].jobs[0]
        maze = maze_task(job)
        theta, features = load_final_state(job)
        b = float(maze.get("bound", 1.0))
        axis = np.linspace(-b, b, grid)
        xx, yy = np.meshgrid(axis, axis, indexing="xy")  # row i is x2 = axis[i]
        value = q_values(theta, features, np.stack([xx, yy], axis=-1)).max(axis=-1)
        path, how = greedy_path(theta, features, maze, env_factory)
        panels.append((c, maze, b, value, path, how))

    n = len(panels)
    cols = n if n <= 4 else min(4, -(-n // 2))
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 4.0 * rows), layout="constrained",
                             squeeze=False)
    outline = [pe.Stroke(linewidth=3.2, foreground="black"), pe.Normal()]
    for ax, (c, maze, b, value, path, how) in zip(axes.flat, panels, strict=False):
        # a colour scale per panel: reward sources lift an agent's values well above the others'
        vmin, vmax = float(value.min()), float(value.max())
        if vmax - vmin < 1e-12:  # an untrained agent: a flat map still needs a colour range
            vmin, vmax = vmin - 0.5, vmax + 0.5
        image = ax.imshow(value, origin="lower", extent=(-b, b, -b, b), cmap="viridis",
                          vmin=vmin, vmax=vmax, interpolation="nearest")
        fig.colorbar(image, ax=ax, shrink=0.8, pad=0.02, label=r"$\mathrm{max}_a\,Q(x, a)$")
        for x1, y1, x2, y2 in maze["walls"]:
            ax.plot([x1, x2], [y1, y2], color="black", lw=4, solid_capstyle="round")
        ax.add_patch(Circle(maze["goal"], maze["goal_radius"], facecolor="gold", alpha=0.6,
                            edgecolor="black", lw=1.2, label="goal"))
        ax.plot(path[:, 0], path[:, 1], color="white", lw=1.8, marker=".", ms=5,
                path_effects=outline, label="greedy path")
        ax.plot(*maze["start"], marker="o", ms=8, color="white", mec="black", ls="none",
                label="start")
        ax.plot(*path[-1], marker="X", ms=10, color="tab:red", mec="black", ls="none",
                label="path's end")
        ax.add_patch(Rectangle((-b, -b), 2 * b, 2 * b, fill=False, edgecolor="black", lw=1.5))
        margin = 0.06 * b  # a path that leaves the area ends one sub-step outside it
        ax.set_xlim(-b - margin, b + margin)
        ax.set_ylim(-b - margin, b + margin)
        ax.set_aspect("equal")
        ax.set_xlabel("$x_1$")
        ax.set_ylabel("$x_2$")
        ax.set_title(f"{c['label']}\ngreedy path: {how}", fontsize=8.5,
                     color=c["agent"].look["color"])
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    axes.flat[0].legend(loc="lower left", fontsize=7, framealpha=0.8)
    fig.suptitle(title)
    fig.savefig(out, dpi=style.DPI)
    plt.close(fig)


def add_episode_options(parser: argparse.ArgumentParser) -> None:
    """``--smooth N`` and ``--last N``, which every tool that draws learning curves takes."""
    parser.add_argument("--smooth", type=int, default=0, metavar="N",
                        help="show a trailing moving average over N episodes of each learning "
                             "curve (default: off; the table is never smoothed)")
    parser.add_argument("--last", type=int, metavar="N",
                        help="episodes at the end that the table's 'last episodes' numbers "
                             "average (default: the jobs' config.last_episodes)")


def check_episode_options(parser: argparse.ArgumentParser,
                          args: argparse.Namespace) -> argparse.Namespace:
    if args.smooth < 0:
        parser.error(f"--smooth must be >= 0, got {args.smooth}")
    if args.last is not None and args.last < 1:
        parser.error(f"--last must be >= 1, got {args.last}")
    return args


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m mixfs_torch.analysis.navigation",
        description="Figs. 4 and 5 (paper section 5): mean return per episode per agent with "
                    "95% bootstrap bands over runs; prints a Markdown table of the area under "
                    "the curve and the mean return over the last episodes (the jobs' "
                    "config.last_episodes, or --last).")
    parser.add_argument("dirs", nargs="+", metavar="MULTIRUN_DIR",
                        help="Hydra multirun directories of navigation jobs (or job directories)")
    parser.add_argument("--out", type=Path, default=Path("fig4.png"),
                        help="PNG of the learning curves (default: %(default)s)")
    parser.add_argument("--title", default="Learning curves of the navigation task",
                        help="figure title, e.g. \"Fig. 4: map wall\" (default: %(default)s)")
    parser.add_argument("--maze", type=Path, metavar="PNG",
                        help="also draw each agent's value function and greedy path (run 0) "
                             "on the maze into this PNG")
    add_episode_options(parser)
    sweeps.add_group_by_option(parser)
    parser.add_argument("--table-only", action="store_true", help="print the table, no figures")
    args = check_episode_options(parser, parser.parse_args(argv))
    sweeps.setup_logging()
    try:
        jobs = sweeps.load_jobs(args.dirs, sweeps.NAVIGATION)
        last = sweeps.last_episodes(jobs, args.last)
        curves = learning_curves(sweeps.settings(jobs, args.group_by)[1], last)
    except sweeps.SweepError as e:
        parser.error(str(e))
    print(table(curves, last))
    if args.table_only:
        return
    for out in (args.out, args.maze):
        if out is not None:
            out.parent.mkdir(parents=True, exist_ok=True)
    plot_curves(curves, args.out, args.title, args.smooth)
    log.info("wrote %s", args.out)
    if args.maze is not None:
        try:
            plot_maze(curves, args.maze, f"{args.title}: value function and greedy path of run 0")
        except sweeps.SweepError as e:
            parser.error(str(e))
        log.info("wrote %s", args.maze)


if __name__ == "__main__":
    main()
