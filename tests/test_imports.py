"""Import hygiene: the parts that need no torch load without it, and `import tenext` stays cheap."""

from __future__ import annotations

import subprocess
import sys

import pytest

NO_TORCH = "import sys; sys.modules['torch'] = None\n"


@pytest.mark.parametrize("module", ["tenext.nav.controller", "tenext.nav.world", "tenext.data.synthetic",
                                    "tenext.data.formats", "tenext.data.labels"])
def test_imports_without_torch(module: str) -> None:
    code = NO_TORCH + f"import {module}\nimport tenext\nassert tenext.get_num_threads() >= 1\n"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_lazy_attributes_resolve_and_unknown_ones_raise() -> None:
    import tenext

    assert tenext.SparseTensor.__name__ == "SparseTensor"
    assert hasattr(tenext.nn, "Conv3d") and hasattr(tenext.data, "find_scans")
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = tenext.nope
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = tenext.data.nope
