"""``python -m tenext.infer``: see `tenext.infer.cli` (and `tenext._allocator` for the allocator setting)."""

from tenext._allocator import tune_allocator
from tenext.infer.cli import main

tune_allocator()
raise SystemExit(main())
