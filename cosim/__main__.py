"""``python -m cosim ...`` is the ``cosim`` command (``cosim hil`` starts its nodes this way)."""
import sys

from cosim.entry import exit_after, main

exit_after(main())
