"""``python -m mixfs_torch.control``: learning to control a task, every run at once.

``env=maze2d`` (the paper's maze, Figs. 4 and 5), ``env=mountain_car`` (a batched twin of
Gymnasium's ``MountainCar-v0``) or ``env=gym`` (any Gymnasium env through the bridge), with the
groups ``agent=``, ``planner=`` and ``model=``. ``python -m mixfs_torch.navigate`` is the same app
under the maze's name.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from mixfs_torch.app import CONFIG_DIR, run_job
from mixfs_torch.cli import checked


def control(cfg: DictConfig) -> float | None:
    """The job: ``train`` through the app's clean exits, then the summary on stdout."""
    # imported by the job, not by the process that launches a sweep's jobs (torch is slow to load)
    from mixfs_torch.experiments.control import summary, train

    metrics = run_job(cfg, train)
    if metrics is None:  # a sweep's job that was stopped, or never started
        return None
    print(summary(metrics))  # noqa: T201  (the app's answer to the person who ran it)
    return metrics["auc_mean"]


@checked("control")
@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="control")
def main(cfg: DictConfig) -> float | None:
    return control(cfg)


if __name__ == "__main__":
    main()
