"""``python -m mixfs_torch.navigate``: Figs. 4 and 5, learning in the 2-D maze (section 5)."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from mixfs_torch.app import run_job


def _validate(cfg: DictConfig) -> None:
    from mixfs_torch.experiments.navigation import validate

    if not cfg.get("resume"):  # a resumed job is validated with the config it was started with
        validate(cfg)


@hydra.main(version_base="1.3", config_path="../conf", config_name="navigate")
def main(cfg: DictConfig) -> float:
    # imported by the job, not by the process that launches a sweep's jobs (torch is slow to load)
    from mixfs_torch.experiments.navigation import summary, train

    metrics = run_job(cfg, _validate, train)
    print(summary(metrics))  # noqa: T201  (the app's answer to the person who ran it)
    return metrics["auc_mean"]


if __name__ == "__main__":
    main()
