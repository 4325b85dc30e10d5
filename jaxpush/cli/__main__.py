"""``python -m jaxpush.cli``: the command line, as the ``jaxpush`` script runs it."""

import sys

from jaxpush.cli.main import main

sys.exit(main())
