"""Family-specific integrator names resolve without importing the family first."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_family_integrator_names_resolve_in_a_fresh_process():
    code = ("import sys, jaxpba.integrators as I\n"
            "assert 'jaxpba.rigid' not in sys.modules\n"
            "print(type(I.get('implicit_midpoint')).__name__, type(I.get('rk2')).__name__)\n"
            "try:\n    I.get('no_such_method')\nexcept ValueError as e:\n    print('ERR', e)\n")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu"})
    assert p.returncode == 0, p.stderr
    first, err = p.stdout.splitlines()[:2]
    assert first == "ImplicitMidpoint Heun"
    assert "unknown 'no_such_method'" in err and "implicit_midpoint" in err and "symplectic_euler" in err
