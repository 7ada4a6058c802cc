"""The main demo (README's first command) runs at JAXPBA_SMALL=1 and writes its picture."""
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_demo_runs_small_and_writes_picture(tmp_path):
    out = tmp_path / "demo.png"
    env = dict(os.environ, JAXPBA_SMALL="1", MPLBACKEND="Agg")
    p = subprocess.run([sys.executable, str(ROOT / "examples" / "demo.py"), "--out", str(out)], cwd=tmp_path,
                       env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "recovered" in p.stdout and "iter" in p.stdout and f"wrote {out}" in p.stdout
    assert "stopped after" in p.stdout
    err = float(p.stdout.split("max relative constant error")[1].split()[0])
    assert err < 1e-2, p.stdout                  # the hidden constants are recovered to 1%
    assert out.exists() and out.stat().st_size > 10_000
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
