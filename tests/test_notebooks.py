import os
import subprocess
import sys
from pathlib import Path

import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


@pytest.mark.parametrize("name", ["quickstart.ipynb", "results.ipynb"])
def test_notebook_runs(name, tmp_path):
    # Executed as CI would (pytest --nbmake), on a copy, so that its outputs stay out of the repository
    copy = tmp_path / name
    copy.write_bytes((NOTEBOOKS / name).read_bytes())
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "--nbmake", "-q", "-p", "no:cacheprovider", str(copy)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert "1 passed" in done.stdout
    if name == "quickstart.ipynb":
        assert (tmp_path / "runs" / "quickstart" / "bae_unichain.zip").is_file()
