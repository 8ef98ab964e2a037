import pytest

from ahtbench import native
from ahtbench.overcooked import engine
from ahtbench.train import kernels


@pytest.fixture(params=["c", "fallback"])
def backend(request, monkeypatch):
    """Runs a test on the C fast paths (`ahtbench.native`) and again on the numpy and torch code
    that they replace where no C compiler is found."""
    if request.param == "c":
        if native.load(engine._C_SOURCE) is None or kernels.library() is None:
            pytest.skip(f"no C build here: {kernels.status()}")
    else:
        monkeypatch.setattr(native, "load", lambda source: None)
        monkeypatch.setattr(kernels, "library", lambda: None)
    return request.param
