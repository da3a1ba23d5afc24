import sys

from mnslice.cli import main

sys.exit(main())
