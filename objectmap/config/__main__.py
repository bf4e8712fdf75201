"""``python -m objectmap.config --write-default --write-docs``: regenerate the files generated from the schema."""

import sys

from objectmap.config.generate import main

sys.exit(main())
