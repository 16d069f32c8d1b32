"""``python -m mixfs_torch.navigate``: Figs. 4 and 5, learning in the 2-D maze (section 5).

The control app (``mixfs_torch.control``) under the maze's name: the same keys, its jobs in
``outputs/navigate/``.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from mixfs_torch.app import CONFIG_DIR
from mixfs_torch.cli import checked
from mixfs_torch.control import control


@checked("navigate")
@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="navigate")
def main(cfg: DictConfig) -> float | None:
    return control(cfg)  # defined here, so that Hydra names the job (and its folders) navigate


if __name__ == "__main__":
    main()
