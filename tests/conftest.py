import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))  # test helpers (closed_loop.py)


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow: a long closed-loop simulation in a file `make test-fast` otherwise runs (left out there)"
    )
