"""``python -m mixfs_torch.accuracy``: Fig. 2, model accuracy on the 1-D system (section 4)."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from mixfs_torch.app import CONFIG_DIR, run_job
from mixfs_torch.cli import checked


@checked("accuracy")
@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="accuracy")
def main(cfg: DictConfig) -> float | None:
    # imported by the job, not by the process that launches a sweep's jobs (torch is slow to load)
    from mixfs_torch.experiments.accuracy import summary, train

    metrics = run_job(cfg, train)
    if metrics is None:  # a sweep's job that was stopped, or never started
        return None
    print(summary(metrics))  # noqa: T201  (the app's answer to the person who ran it)
    return metrics["rms_mean"][-1]


if __name__ == "__main__":
    main()
