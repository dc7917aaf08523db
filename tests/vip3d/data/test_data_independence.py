"""vip3d.data reads datasets from disk only: importing it pulls in neither simscenes nor renderers."""
import subprocess
import sys


def test_vip3d_data_imports_no_simulator():
    code = ("import sys, vip3d.data, vip3d.data.dataset, vip3d.data.ground_truth; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('simscenes', 'renderers')); "
            "print(bad); sys.exit(1 if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
