"""``python -m mixfs_torch.navigate``: Figs. 4 and 5, learning in the 2-D maze (section 5)."""

from __future__ import annotations

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from mixfs_torch.experiments.navigation import summary, train


@hydra.main(version_base="1.3", config_path="../conf", config_name="navigate")
def main(cfg: DictConfig) -> float:
    metrics = train(cfg, output_dir=HydraConfig.get().runtime.output_dir)
    print(summary(metrics))  # noqa: T201  (the app's answer to the person who ran it)
    return metrics["auc_mean"]


if __name__ == "__main__":
    main()
