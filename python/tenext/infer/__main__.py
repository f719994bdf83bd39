"""``python -m tenext.infer``: see `tenext.infer.cli`."""

from tenext.infer.cli import main

raise SystemExit(main())
