"""Every HIL test times forwarder threads of this process: each runs with the heap frozen
(``frozen_heap`` in tests/conftest.py says why)."""
import pytest


@pytest.fixture(autouse=True)
def _frozen(frozen_heap):
    yield
