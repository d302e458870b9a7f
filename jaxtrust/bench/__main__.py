import sys

from jaxtrust.bench.cli import main

sys.exit(main())
