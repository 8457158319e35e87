import sys

from bitrap.cli import main

sys.exit(main())
