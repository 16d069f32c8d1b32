"""``python -m mixfs_torch.analysis VERB ...`` (``mixfs_torch.analysis.cli``)."""

import sys

from mixfs_torch.analysis.cli import main

sys.exit(main())
