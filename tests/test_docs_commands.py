"""Every shell command quoted in the docs still works as written.

The commands are taken from README.md, the pages of docs/, experiments/README.md and the
notebooks (markdown cells, and ``!``/``%`` lines of code cells): lines of ```` ```bash ````/``sh``/``console``
fences and inline ``code`` spans that start with ``snakejax``, ``python -m snakejax``,
``python experiments/…``, ``python -m pytest`` or ``pip install`` (after any ``VAR=value``
prefix).  Each is checked without doing its work:

* ``snakejax …`` — parsed by the CLI's own parser (:func:`snakejax.cli.build_parser`):
  an unknown flag, a bad value or a bad choice fails.  A usage synopsis (``[--flag X]``,
  ``a|b`` alternatives, ``…``) is checked flag by flag: every ``--flag`` must exist in that
  command, every alternative of a flag with choices must be one of them.  A line that starts
  with ``…`` continues the previous command of its file and is parsed as that command plus
  its own arguments.  Controllers named (positionally or ``--controller``) must be a preset
  or a file in the repository.
* ``python experiments/X.py …`` — the script must exist; its ``main`` runs with its
  ``argparse`` parser intercepted right after parsing (so the quoted arguments are parsed
  exactly as a user's would be, and nothing is computed).
* ``python -m pytest …`` — every test file named exists.
* ``pip install …`` — not run; every extra named (``.[dev]``) exists in pyproject.toml.

A failure names the file, the line and the command.  A few cheap quoted commands are also
run for real (``@pytest.mark.slow``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pathlib
import re
import runpy
import shlex
import sys
import tomllib

import pytest

from snakejax.cli import COMMANDS, build_parser
from snakejax.cli.defaults import PRESETS

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "experiments" / "README.md",
        *sorted((ROOT / "notebooks").glob("*.ipynb"))]
ERROR_TABLE = ROOT / "docs" / "cli.md"  # the bad-input table (README.md links to it)
STARTS = ("snakejax", "python -m snakejax", "python experiments/", "python -m pytest", "pip install")
FENCES = ("bash", "sh", "console", "shell")
# Names the docs use as placeholders, and the one file the error table names because it is missing.
PLACEHOLDER = re.compile(r"^(?:[A-Z][A-Z_]*(?:\.json)?|PATH\.json|CONTROLLER\.json|[A-Z][A-Z_]*/\S+|C|X|<\w+>)$")
EXPECTED_MISSING = {"missing.json"}


class Quoted:
    """One quoted command: where it is and what it says."""

    def __init__(self, path: pathlib.Path, line: int, text: str):
        self.path, self.line, self.text = path, line, text

    def __repr__(self):
        return f"{self.path.relative_to(ROOT)}:{self.line}: {self.text}"


def _clean(cmd: str) -> str:
    cmd = cmd.strip().strip("`").strip()
    cmd = cmd.replace("\\|", "|")
    if cmd.startswith("$ "):
        cmd = cmd[2:]
    # Shell comments after the command (fences).
    cmd = re.sub(r"\s+#\s.*$", "", cmd)
    return cmd.strip()


def _command_start(cmd: str) -> str | None:
    """The command with any ``VAR=value`` prefix dropped, if it is one of ours, else None."""
    body = re.sub(r"^(?:[A-Z_][A-Z0-9_]*=\S*\s+)+", "", cmd)
    if body.startswith("…") or body.startswith("..."):
        # a continuation ("… --flag X") of the previous command; "… some words …" is elided prose
        return body if body.lstrip(".…").lstrip().startswith(("-", "[")) else None
    if re.match(r"snakejax(?: \S+)?: error:", body):  # the CLI's error line, quoted
        return None
    if body in ("snakejax", "python"):  # the package's or the tool's name, not a command
        return None
    return body if any(body == s or body.startswith(s + " ") or (s.endswith("/") and body.startswith(s))
                       for s in STARTS) else None


def _normalise(cmd: str) -> str:
    """``$REPO/.venv/bin/python $REPO/experiments/x.py`` → ``python experiments/x.py``; a
    leading ``(`` of a subshell and a trailing ``)`` dropped."""
    cmd = cmd.strip().lstrip("(").strip()
    cmd = re.sub(r"(?:^|(?<=\s))\S*/(?:bin/)?python3?(?=\s)", "python", cmd)
    cmd = re.sub(r"(?<=python )\S*/(experiments/\S+)", r"\1", cmd)
    return re.sub(r"\)\s*$", "", cmd).strip()


def _from_markdown(path, text: str):
    out = []
    lines = text.splitlines()
    fence, prose = None, []
    k = 0
    while k < len(lines):
        stripped = lines[k].strip()
        if stripped.startswith("```"):
            fence = None if fence is not None else (stripped[3:].strip() or "text")
            prose.append("")
            k += 1
            continue
        if fence is None:
            prose.append(lines[k])
            k += 1
            continue
        prose.append("")
        first, line = k + 1, lines[k]
        while line.rstrip().endswith("\\") and k + 1 < len(lines):  # a continued shell line
            k += 1
            prose.append("")
            line = line.rstrip()[:-1] + " " + lines[k].strip()
        k += 1
        if fence in FENCES:
            for part in re.split(r"\s*(?:&&|;)\s*", re.sub(r"\s+#\s.*$", "", line)):
                body = _command_start(_clean(_normalise(part)))
                if body:
                    out.append(Quoted(path, first, body))
    # Inline code spans of the prose (fences blanked out), which may run over a line break.
    joined = "\n".join(prose).replace("\\|", "\x00")
    for m in re.finditer(r"`([^`]+)`", joined):
        span = " ".join(m.group(1).replace("\x00", "|").split())
        body = _command_start(_clean(span))
        if body:
            out.append(Quoted(path, joined.count("\n", 0, m.start()) + 1, body))
    return sorted(out, key=lambda q: q.line)


def _from_notebook(path):
    nb = json.loads(path.read_text())
    out = []
    for c, cell in enumerate(nb["cells"]):
        src = "".join(cell["source"])
        where = pathlib.Path(f"{path}#cell{c}")
        if cell["cell_type"] == "markdown":
            out += _from_markdown(where, src)
        elif cell["cell_type"] == "code":
            for i, line in enumerate(src.splitlines(), 1):
                s = line.strip()
                if s.startswith("!") or s.startswith("%"):
                    cmd = s.lstrip("!%").strip()
                    if cmd.startswith(("pip ", "system ", "sx ")) and not cmd.startswith("pip install"):
                        cmd = cmd.split(None, 1)[1]
                    body = _command_start(_clean(cmd))
                    if body:
                        out.append(Quoted(where, i, body))
    return out


def quoted_commands() -> list[Quoted]:
    found = []
    for path in DOCS:
        found += _from_notebook(path) if path.suffix == ".ipynb" else _from_markdown(path, path.read_text())
    # A "…" line continues the last full snakejax command of the same file.
    last: dict[str, str] = {}
    for q in found:
        key = str(q.path).split("#")[0]
        if q.text.startswith(("…", "...")):
            rest = q.text.lstrip(".…").strip()
            base = last.get(key)
            q.text = f"{base} {rest}" if base else q.text
            q.continued = True
        elif q.text.startswith(("snakejax", "python -m snakejax")) and "[" not in q.text:
            last[key] = q.text
    return found


QUOTED = quoted_commands()


def _id(q):
    return f"{q.path.relative_to(ROOT).as_posix()}:{q.line}"


def _argv(q) -> list[str]:
    try:
        return shlex.split(q.text)
    except ValueError as e:
        pytest.fail(f"{q!r}: not a shell command ({e})")


def _is_synopsis(text: str) -> bool:
    """A usage line: ``[optional]`` parts, ``a|b`` alternatives, ``…``, or metavariables
    (``--replicas R``, ``--devices N``, ``<command>``) in place of values."""
    if any(ch in text for ch in "[]|…") or "<command>" in text or "..." in text:
        return True
    return any(re.fullmatch(r"[A-Z][A-Z0-9_]*", tok) for tok in text.split()[1:])


def _subparser(command: str) -> argparse.ArgumentParser:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return parser if command is None else sub.choices[command]


def _check_controller(q, name):
    if name is None or name in PRESETS or PLACEHOLDER.match(name) or name in EXPECTED_MISSING:
        return
    assert (ROOT / name).is_file(), f"{q!r}: controller {name!r} is neither a preset ({', '.join(PRESETS)}) nor a file"


def _check_synopsis(q, argv):
    """Every ``--flag`` of a usage line exists in its command; every ``a|b`` alternative of a flag
    with choices is one of them."""
    command = next((a for a in argv if a in COMMANDS), None)
    parser = _subparser(command)
    top = _subparser(None)
    options = {**top._option_string_actions, **parser._option_string_actions}
    tokens = [t.strip("[]") for t in argv]
    for k, tok in enumerate(tokens):
        if not tok.startswith("--"):
            continue
        flag = tok.split("=")[0]
        assert flag in options, f"{q!r}: {command or 'snakejax'} has no option {flag}"
        action = options[flag]
        if action.choices and k + 1 < len(tokens) and "|" in tokens[k + 1]:
            for alt in tokens[k + 1].split("|"):
                assert alt in action.choices, f"{q!r}: {flag} {alt!r} is not one of {sorted(action.choices)}"
    if command in ("evaluate", "animate"):
        pos = [t for t in tokens[tokens.index(command) + 1:] if t and not t.startswith("-")]
        if pos:
            for alt in pos[0].split("|"):
                _check_controller(q, alt)


class _Parsed(Exception):
    def __init__(self, namespace):
        self.namespace = namespace


def parse_experiment(script: pathlib.Path, args: list[str]):
    """Run ``script``'s ``main`` on ``args`` up to its ``parse_args`` and return the namespace
    (nothing after the parse runs).  An argparse error raises SystemExit(2) with its message."""
    original = argparse.ArgumentParser.parse_args

    def intercept(self, argv=None, namespace=None):
        raise _Parsed(original(self, args if argv is None else argv, namespace))

    module = runpy.run_path(str(script), run_name="docs_check")
    main = module["main"]
    saved = sys.argv
    argparse.ArgumentParser.parse_args = intercept
    sys.argv = [str(script), *args]
    try:
        try:
            main(args) if main.__code__.co_argcount else main()
        except _Parsed as p:
            return p.namespace
        raise AssertionError(f"{script.name}: main() returned without parsing its arguments")
    finally:
        argparse.ArgumentParser.parse_args = original
        sys.argv = saved


def test_the_docs_quote_commands():
    """The extraction finds the commands (an empty list would pass everything below)."""
    texts = [q.text for q in QUOTED]
    assert len(QUOTED) > 30, QUOTED
    assert any(t.startswith("snakejax train") for t in texts)
    assert any(t.startswith("python experiments/") for t in texts)
    assert any(t.startswith("pip install") for t in texts)
    assert any("notebooks" in str(q.path) for q in QUOTED), "no command found in the notebooks"


@pytest.mark.parametrize("q", [q for q in QUOTED if q.text.startswith(("snakejax", "python -m snakejax"))], ids=_id)
def test_snakejax_command_parses(q, capsys):
    argv = _argv(q)
    argv = argv[3:] if argv[:3] == ["python", "-m", "snakejax"] else argv[1:]
    if _is_synopsis(q.text) and not getattr(q, "continued", False):
        _check_synopsis(q, argv)
        return
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:
        err = capsys.readouterr().err.strip().splitlines()
        if e.code == 0:  # --help, --version
            return
        pytest.fail(f"{q!r}: the CLI rejects it: {err[-1] if err else e}")
    name = getattr(args, "controller_option", None) or getattr(args, "controller", None)
    if args.command in ("evaluate", "animate") and name is None and len(argv) > 1:
        # (a bare "snakejax evaluate" is the command's name in prose, not an invocation)
        pytest.fail(f"{q!r}: names no controller, so it stops with 'no controller given'")
    _check_controller(q, name)


@pytest.mark.parametrize("q", [q for q in QUOTED if q.text.startswith("python experiments/")], ids=_id)
def test_experiment_command_parses(q, capsys):
    argv = _argv(q)
    script = ROOT / argv[1]
    assert script.is_file(), f"{q!r}: no such script {argv[1]}"
    if _is_synopsis(q.text):
        flags = [t.strip("[]").split("=")[0] for t in argv[2:] if t.strip("[]").startswith("--")]
        helptext = _experiment_help(script, capsys)
        for flag in flags:
            assert re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", helptext), f"{q!r}: {argv[1]} has no option {flag}"
        return
    try:
        ns = parse_experiment(script, argv[2:])
    except SystemExit as e:
        err = capsys.readouterr().err.strip().splitlines()
        if e.code not in (0, None):
            pytest.fail(f"{q!r}: {argv[1]} rejects it: {err[-1] if err else e}")
        return
    specs = getattr(ns, "controller", None) or []
    for spec in [specs] if isinstance(specs, str) else specs:  # --controller [LABEL=]PATH, repeatable or one
        path = spec.split("=", 1)[-1]
        if not path.startswith("runs/"):  # runs/ is what the quoted training commands write
            _check_controller(q, path)


def _experiment_help(script, capsys) -> str:
    with contextlib.suppress(SystemExit):
        parse_experiment(script, ["--help"])
    return capsys.readouterr().out


@pytest.mark.parametrize("q", [q for q in QUOTED if q.text.startswith("python -m pytest")], ids=_id)
def test_pytest_command_names_existing_tests(q):
    for arg in _argv(q)[3:]:
        if arg.startswith("tests/"):
            assert (ROOT / arg.split("::")[0]).exists(), f"{q!r}: no such test file {arg}"


@pytest.mark.parametrize("q", [q for q in QUOTED if q.text.startswith("pip install")], ids=_id)
def test_pip_install_extras_exist(q):
    extras = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"].get("optional-dependencies", {}))
    for arg in _argv(q)[2:]:
        m = re.fullmatch(r"\.\[([\w,\s-]+)\]", arg.strip("'\""))
        if not m:
            continue
        for extra in m.group(1).split(","):
            assert extra.strip() in extras, f"{q!r}: pyproject.toml has no extra {extra.strip()!r} ({sorted(extras)})"


def test_a_stale_command_is_reported_with_file_and_line(tmp_path, capsys):
    """The checks above fail on a stale command and say where it is quoted."""
    doc = tmp_path / "doc.md"
    doc.write_text("intro\n\n```bash\nsnakejax evaluate lee2009 --no-such-flag\n```\n")
    (q,) = _from_markdown(doc, doc.read_text())
    q.path = ROOT / "doc.md"
    with pytest.raises(pytest.fail.Exception, match=r"doc\.md:4: snakejax evaluate lee2009 --no-such-flag"):
        test_snakejax_command_parses(q, capsys)
    doc.write_text("Install with `pip install -e .[nosuchextra]`, then\n`python experiments/headline.py\n--nudges x`.\n")
    pip, script = _from_markdown(doc, doc.read_text())
    pip.path = script.path = ROOT / "doc.md"
    with pytest.raises(AssertionError, match=r"doc\.md:1: pip install .*no extra 'nosuchextra'"):
        test_pip_install_extras_exist(pip)
    with pytest.raises(pytest.fail.Exception, match=r"doc\.md:2: python experiments/headline.py --nudges x: .*invalid int"):
        test_experiment_command_parses(script, capsys)


def _error_table():
    """(quoted, message) of each row of the bad-input table (:data:`ERROR_TABLE`, under a
    "What happens on bad input" heading of any level) whose input is one concrete command (no
    placeholder) and whose message is one code span."""
    rows, inside = [], False
    for i, line in enumerate(ERROR_TABLE.read_text().splitlines(), 1):
        if re.match(r"#+ What happens on bad input", line):
            inside = True
        elif inside and line.startswith("#"):
            break
        if not (inside and line.startswith("| `snakejax ")):
            continue
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        cmds = re.findall(r"`([^`]+)`", cells[0].replace("\\|", "|"))
        msgs = re.findall(r"`([^`]+)`", cells[1].replace("\\|", "|"))
        if len(cmds) == 1 and len(msgs) == 1 and not _is_synopsis(cmds[0]):
            rows.append((Quoted(ERROR_TABLE, i, cmds[0]), msgs[0]))
    return rows


ERRORS = _error_table()


def test_the_error_table_is_found():
    assert len(ERRORS) >= 5, ERRORS


@pytest.mark.parametrize("q,message", ERRORS, ids=[_id(q) for q, _ in ERRORS])
def test_error_table_commands_print_their_message(q, message, capsys, tmp_path, monkeypatch):
    """The bad-input table's commands stop with exit 2 and the message it quotes ("…" stands
    for any text), before any rollout."""
    from snakejax.cli import main

    (tmp_path / "docs").symlink_to(ROOT / "docs")  # the shipped controllers, as quoted (read only)
    monkeypatch.chdir(tmp_path)  # nothing quoted may write into the repository
    assert main(_argv(q)[1:]) == 2, f"{q!r}: did not stop with exit status 2"
    err = capsys.readouterr().err
    pattern = ".*".join(re.escape(part.strip()) for part in message.split("…"))
    assert re.search(pattern, err), f"{q!r}: the docs say {message!r}, the CLI says {err.strip()!r}"


@pytest.mark.slow
def test_cheap_quoted_evaluate_runs(capsys):
    """``snakejax evaluate lee2009`` as quoted (one rollout) really runs."""
    from snakejax.cli import main

    assert main(["evaluate", "lee2009", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert "score" in out
