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


def test_generate_bare_version_says_which_version_is_which(capsys):
    """`generate --version` (no NAME) is no program version: one line says what the spellings mean."""
    with pytest.raises(SystemExit) as exc:
        simscenes_main(["generate", "--version"])
    assert exc.value.code == 2
    assert capsys.readouterr().err.splitlines()[-1] == (
        "simscenes generate: error: --version here names the dataset's table folder (now --dataset-version NAME); "
        "the program's version is `simscenes --version`")


@pytest.mark.parametrize("spelling", [["--dataset-version", "v1.0-zz"], ["--version", "v1.0-zz"]])
@pytest.mark.parametrize("prog, main, command", [("simscenes", simscenes_main, "validate"),
                                                 ("simscenes", simscenes_main, "view"),
                                                 ("vip3d", vip3d_main, "visualize")])
def test_dataset_version_new_and_old_spelling(tmp_path, capsys, spelling, prog, main, command):
    """Both spellings name the table folder: the one asked for is the one reported missing."""
    (tmp_path / "v1.0-a").mkdir()
    outputs = [] if command == "validate" else ["-o", str(tmp_path / "x.rrd")]
    assert main([command, "--data", str(tmp_path), *spelling, *outputs]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "v1.0-zz" in err and err.startswith(f"{prog} {command}: error: ")


def test_two_different_dataset_versions_are_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        simscenes_main(["validate", "--data", str(tmp_path), "--dataset-version", "v1.0-a", "--version", "v1.0-b"])
    assert exc.value.code == 2
    assert capsys.readouterr().err.splitlines()[-1] == (
        "simscenes validate: error: two dataset versions given (v1.0-a and v1.0-b); give one --dataset-version")
