import sys

from obeyed_core.cli import main

sys.exit(main())
