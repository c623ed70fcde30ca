"""``python -m ppcm_gui.app``: the operator console."""

import sys

from ppcm_gui.app.run import main

sys.exit(main())
