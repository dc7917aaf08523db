"""`simscenes --version` and `vip3d --version`: the installed distribution's version, exit 0."""
import importlib.metadata

import pytest

from simscenes.cli import main as simscenes_main
from vip3d.cli import main as vip3d_main


@pytest.mark.parametrize("prog, main", [("simscenes", simscenes_main), ("vip3d", vip3d_main)])
def test_version_names_the_installed_distribution(prog, main, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"{prog} {importlib.metadata.version('simscenes-vip3d')}"


def test_generate_version_is_still_the_table_folder(tmp_path, capsys):
    """`generate --version NAME` names the v1.0-NAME folder; only the bare top-level flag prints."""
    with pytest.raises(SystemExit) as exc:
        simscenes_main(["generate", "--version"])
    assert exc.value.code == 2  # argparse: --version of generate needs a value
    assert "expected one argument" in capsys.readouterr().err
