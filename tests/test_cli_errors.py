"""The command line a new user meets: one-line errors (exit 2, no traceback) before any work,
``--version``, defaults in every ``--help``, the same controller argument everywhere, and a
``--help`` that starts without jax.  Nothing here compiles a rollout."""

import dataclasses
import os
import re
import subprocess
import sys
from importlib import metadata

import pytest

from snakejax.cli import COMMANDS, build_parser, main

TINY = ["--population", "4", "--iterations", "1", "--march-time", "0.4", "--max-pause", "0.2", "--cycles", "1",
        "--replicas", "2", "--rescore", "2", "--no-figures", "--body", "permeable"]


def _one_error(capsys, argv, command):
    """Run ``snakejax argv``: exit 2 and exactly one line ``snakejax <command>: error: ...``."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip("\n").split("\n")
    assert len(lines) == 1 and lines[0].startswith(f"snakejax {command}: error: "), err
    assert "Traceback" not in err and "np.float" not in err and "np.int" not in err
    return lines[0]


def test_help_imports_no_jax():
    code = (
        "import sys\n"
        "from snakejax.cli import main\n"
        "from snakejax.cli import COMMANDS\n"
        "for argv in (['--help'], *([c, '--help'] for c in COMMANDS), ['--version']):\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit as e:\n"
        "        assert e.code == 0, (argv, e.code)\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib', 'equinox'))\n"
        "assert not heavy, heavy\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"snakejax {metadata.version('snakejax')}"


def test_help_defaults_equal_their_sources():
    from snakejax.cli import defaults
    from snakejax.control.controller import PRESETS
    from snakejax.engine import evaluate
    from snakejax.model import terrain
    from snakejax.model.system import ContactParams
    from snakejax.physics.simulate import DEFAULT_DT
    from snakejax.search.anneal import ALL_STRATEGIES
    from snakejax.train import AGGREGATES, FAMILIES, TrainConfig

    assert defaults.TRAIN == dataclasses.asdict(TrainConfig())
    assert defaults.DEFAULT_DT == DEFAULT_DT == evaluate.DEFAULT_DT
    assert defaults.FRICTION == float(ContactParams().friction)
    assert defaults.STIFFNESS == float(ContactParams().stiffness)
    assert (defaults.BUMP_HEIGHT, defaults.BUMP_WIDTH, defaults.BUMP_DENSITY) == (
        terrain.BUMP_HEIGHT, terrain.BUMP_WIDTH, terrain.BUMP_DENSITY)
    assert defaults.TERRAIN_KINDS == terrain.TERRAIN_KINDS
    assert defaults.PRESETS == tuple(PRESETS)
    assert defaults.STRATEGIES == ALL_STRATEGIES and defaults.AGGREGATES == AGGREGATES
    assert defaults.FAMILIES == FAMILIES
    from snakejax.model.spec import BODIES
    assert defaults.BODIES == tuple(BODIES)
    from snakejax.model.variation import SHIPPED_RANGES
    assert defaults.SHIPPED_RANGES == SHIPPED_RANGES.text()


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_option_shows_its_default(command, monkeypatch, capsys):
    monkeypatch.setenv("COLUMNS", "400")  # one line an option
    with pytest.raises(SystemExit):
        main([command, "--help"])
    blocks, block = [], None  # an option's lines: "  --flag ..." then deeper-indented help
    for line in capsys.readouterr().out.splitlines():
        if re.match(r"  -", line):
            block = [line]
            blocks.append(block)
        elif block is not None and line.startswith("   "):
            block.append(line)
        else:
            block = None
    options = [" ".join(b) for b in blocks if not b[0].strip().startswith("-h, --help")]
    assert len(options) >= 5
    missing = [text.split()[0] for text in options if "default" not in text]
    assert not missing, f"snakejax {command} --help: no default shown for {missing}"


@pytest.mark.parametrize("command", ["evaluate", "animate"])
def test_controller_is_positional_or_an_option(command, capsys):
    from snakejax.cli.options import controller_from_args

    parser = build_parser()
    for argv in ([command, "lee2009"], [command, "--controller", "lee2009"], [command, "--slope", "0.1", "lee2009"]):
        assert controller_from_args(parser.parse_args(argv)) == "lee2009"
    assert "no controller given" in _one_error(capsys, [command], command)
    assert "two controllers" in _one_error(capsys, [command, "a.json", "--controller", "b.json"], command)


def test_every_oserror_and_valueerror_is_one_line(capsys, monkeypatch):
    import snakejax.cli.demo as demo

    for exc in (OSError(13, "Permission denied", "/x/y"), PermissionError("no write access to /x"),
                FileExistsError("/x exists"), NotADirectoryError("/x is a file"), FileNotFoundError("no /x"),
                FloatingPointError("blew up at t = 1.5"), ValueError("first line\nsecond line"), OSError("disk full")):
        def boom(args, exc=exc):
            raise exc

        monkeypatch.setattr(demo, "run", boom)
        line = _one_error(capsys, ["demo"], "demo")
        assert line.split("error: ", 1)[1] in {"/x/y: Permission denied", "first line second line", str(exc)}


@pytest.mark.parametrize("case", ["proc", "file", "under-file", "unwritable"])
def test_out_is_checked_before_any_work(case, tmp_path, capsys):
    afile = tmp_path / "notes.txt"
    afile.write_text("x")
    if case == "unwritable":
        if os.geteuid() == 0:
            pytest.skip("root writes anywhere")
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
    value = {"proc": "/proc/snakejax-run", "file": str(afile), "under-file": f"{afile}/run",
             "unwritable": str(tmp_path / "locked" / "run")}[case]
    for argv, command in ((["train", *TINY, "--out", value], "train"), (["demo", "--out", value], "demo"),
                          (["animate", "lee2009", "--out", f"{value}/lee.gif"], "animate")):
        line = _one_error(capsys, argv, command)
        assert f"--out {argv[argv.index('--out') + 1]}:" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["notes.txt"] + (["locked"] if case == "unwritable" else []))


def test_resume_on_a_file_or_a_folder_that_is_no_run(tmp_path, capsys):
    afile = tmp_path / "run.txt"
    afile.write_text("x")
    assert "is not a run folder (it is a file)" in _one_error(capsys, ["train", "--resume", str(afile)], "train")
    assert "does not exist" in _one_error(capsys, ["train", "--resume", str(tmp_path / "none")], "train")
    assert "is not a run folder" in _one_error(capsys, ["train", "--resume", str(tmp_path)], "train")


def test_implausible_slope_is_refused_naming_slope_and_friction(tmp_path, capsys):
    out = tmp_path / "run"
    line = _one_error(capsys, ["train", *TINY, "--slope", "1e9", "--out", str(out)], "train")
    assert "--slope 1000000000.0" in line and "friction" in line and "--friction 1.0" in line
    line = _one_error(capsys, ["train", *TINY, "--slopes", "0,0.6", "--friction", "0.5", "--out", str(out)], "train")
    assert "--slopes 0.6" in line and "--friction 0.5" in line
    assert not out.exists()  # refused before any work


@pytest.mark.parametrize("flag,value", [("--dt", "-1"), ("--dt", "10"), ("--population", "0"),
                                        ("--population", "1000000000"), ("--cycles", "0"),
                                        ("--replica-noise", "-1"), ("--cooling", "2")])
def test_config_errors_name_the_flag_typed(flag, value, tmp_path, capsys):
    """A value the config (or the annealing schedule) refuses is reported under its flag, before any output."""
    out = tmp_path / "run"
    line = _one_error(capsys, ["train", flag, value, "--out", str(out)], "train")
    assert line.startswith(f"snakejax train: error: {flag} ") and value.lstrip("-") in line, line
    assert "Config." not in line and not out.exists()


def test_more_nudges_than_fit_are_refused(capsys):
    line = _one_error(capsys, ["evaluate", "lee2009", "--nudges", "1000000000"], "evaluate")
    assert "--nudges must be in [0, 1,048,576], got 1000000000" in line
