import sys

from objectmap.cli import main

sys.exit(main())
