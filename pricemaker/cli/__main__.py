"""``python -m pricemaker.cli``: how ``pricemaker run`` starts its services."""

import sys

from pricemaker.cli import main

sys.exit(main())
