"""``snakejax view``: the self-contained 3D page, its data against the scored rollout, and the
page itself driven in a real browser (Debian's Chromium through Playwright, software WebGL).

The browser checks skip, naming why, where Chromium or Playwright is missing; ``.ci/run``
installs both.  Nothing is downloaded: Playwright drives ``/usr/bin/chromium``.
"""

from __future__ import annotations

import base64
import io
import json
import math
import os
import re
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from snakejax.cli import main

SECONDS = 1.5
DT = 5e-4
STRIDE = 80  # round(0.04 / DT): the page's frames are 25 per second


def _one_error(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip("\n").split("\n")
    assert len(err) == 1 and err[0].startswith("snakejax view: error: "), err
    return err[0]


def _data(path) -> dict:
    text = path.read_text(encoding="utf-8")
    m = re.search(r'<script type="application/json" id="snakejax-data">(.*?)</script>', text, re.S)
    return json.loads(m.group(1))


def _array(b64, dtype="<f4"):
    return np.frombuffer(base64.b64decode(b64), dtype)


@pytest.fixture(scope="module")
def pages(tmp_path_factory):
    """Pages of lee2009 (1.5 s; with 3 copies; beside another controller) and of a controller
    file whose task is a slope (its whole horizon), made through the command line."""
    from snakejax.control.files import resolve_controller, save_controller, task_record

    d = tmp_path_factory.mktemp("view")
    lee = resolve_controller("lee2009")
    lo, hi = lee.layout.bounds()
    other = np.clip(lee.params + 0.02 * (hi - lo) * np.random.default_rng(1).standard_normal(lee.params.size), lo, hi)
    save_controller(d / "other.json", other, lee.layout, lee.spec, name="other")
    save_controller(d / "sloped.json", lee.params, lee.layout, lee.spec, name="sloped",
                    task=task_record("slope", 0.05, 0.0, 3.0, 2.0, 3))
    out = {}
    for key, argv in {
        "one": ["lee2009", "--seconds", str(SECONDS)],
        "copies": ["lee2009", "--seconds", str(SECONDS), "--copies", "3"],
        "compare": ["lee2009", "--seconds", str(SECONDS), "--compare", str(d / "other.json")],
        "sloped": [str(d / "sloped.json")],
    }.items():
        out[key] = d / f"{key}.html"
        assert main(["view", *argv, "-o", str(out[key])]) == 0
    out["dir"] = d
    return out


# -- the command line --------------------------------------------------------------------------


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    afile = tmp_path / "notes.txt"
    afile.write_text("x")
    assert "not found" in _one_error(capsys, ["view", str(tmp_path / "missing.json")])
    assert "no best_controller.json" in _one_error(capsys, ["view", str(tmp_path)])
    assert "--out /proc/x.html" in _one_error(capsys, ["view", "lee2009", "-o", "/proc/x.html"])
    assert f"--out {afile}/v.html" in _one_error(capsys, ["view", "lee2009", "-o", f"{afile}/v.html"])
    assert "--copies" in _one_error(capsys, ["view", "lee2009", "--copies", "0"])
    for bad in ("0", "-1", "nan", "1e9"):
        assert "--seconds" in _one_error(capsys, ["view", "lee2009", "--seconds", bad])
    assert "not found" in _one_error(capsys, ["view", "lee2009", "--compare", str(tmp_path / "b.json")])
    assert "--terrain" in _one_error(capsys, ["view", "lee2009", "--terrain", "flat", "--slope", "0.1"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


# -- the page and its data ---------------------------------------------------------------------


def test_page_is_one_offline_file_of_compact_data(pages):
    text = pages["one"].read_text(encoding="utf-8")
    markup = re.sub(r"(<script\b[^>]*>).*?</script>|(<style\b[^>]*>).*?</style>", r"\1\2", text, flags=re.S | re.I)
    tags = re.findall(r"<[a-z][^>]*\b(?:src|href|srcset|data)\s*=[^>]*>", markup, re.I)
    assert not tags, tags  # nothing to fetch: every script and style is inline
    assert len(markup) < 10_000 and markup.count("<script") == 3
    assert "three.js r187" in text and "SPDX-License-Identifier: MIT" in text
    d = _data(pages["one"])
    n = math.ceil(SECONDS / DT / STRIDE) * STRIDE
    assert d["frame_count"] == n // STRIDE + 1 and d["frame_dt"] == pytest.approx(0.04)
    w = d["worms"][0]
    assert _array(w["pos"]).shape == (d["frame_count"] * 10 * 3,)
    assert _array(w["quat"]).shape == (d["frame_count"] * 10 * 4,)
    q = _array(w["quat"]).reshape(-1, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)


def test_data_is_the_scored_rollout(pages):
    """Frames, poses and the final centre of mass equal an independent recording of the rollout."""
    from snakejax import center_of_mass, forward_kinematics, resolve_controller
    from snakejax.engine.evaluate import evaluate_trajectory

    lee = resolve_controller("lee2009")
    n = math.ceil(SECONDS / DT / STRIDE) * STRIDE
    system, _, every = evaluate_trajectory(lee.params, frame_dt=DT, spec=lee.spec, layout=lee.layout, n_steps=n)
    frames = jax.tree_util.tree_map(lambda x: x[..., ::STRIDE], every)
    d = _data(pages["one"])
    assert d["frame_count"] == frames.time.shape[0]
    np.testing.assert_allclose(_array(d["time"]), np.asarray(frames.time), atol=1e-6)
    com = np.asarray(center_of_mass(system, frames)).T
    w = d["worms"][0]
    np.testing.assert_allclose(_array(w["com"]).reshape(-1, 3), com, atol=1e-5)
    np.testing.assert_allclose(w["final_com"], com[-1], atol=1e-5)
    kin = forward_kinematics(system, frames)
    pst = np.stack([np.asarray(p) for p in kin.pst], -1).swapaxes(0, 1)  # (F, nb, 3)
    np.testing.assert_allclose(_array(w["pos"]).reshape(pst.shape), pst, atol=1e-5)
    R = _matrices(_array(w["quat"]).reshape(-1, 4)).reshape(pst.shape[:2] + (3, 3))
    Rst = np.stack([np.stack([np.asarray(kin.Rst[a][b]) for b in range(3)], -1) for a in range(3)], -2)
    np.testing.assert_allclose(R, Rst.swapaxes(0, 1), atol=2e-6)
    phase = _array(w["phase"], "u1")
    assert phase[1] == 1  # the gait starts with a march


def _matrices(q):
    """Quaternions (n, 4) as x, y, z, w → rotation matrices (n, 3, 3)."""
    x, y, z, w = q.T.astype(np.float64)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def test_scene_is_the_task_and_the_score_is_evaluates(pages, capsys):
    d = _data(pages["sloped"])
    assert d["scene"].startswith("slope 0.05")
    g = d["ground"]
    z = _array(g["z"]).reshape(g["ny"], g["nx"])
    np.testing.assert_allclose(z[0], 0.05 * np.array([g["x0"], g["x1"]]), rtol=1e-5)
    cmd = d["evaluate"].split()
    assert cmd[:2] == ["snakejax", "evaluate"] and "--slope" in cmd
    capsys.readouterr()
    main([*cmd[1:], "--json"])
    result = json.loads(capsys.readouterr().out)
    outcome = d["worms"][0]["outcome"]
    assert outcome["completed"] and result["score"] == outcome["score"]
    assert result["distance"] == outcome["distance"]


def test_contact_forces_are_the_engines():
    """Ground: f_n = max(0, k d − c v_n) per point.  Segment pairs: with the body at rest (no
    friction) the pair forces and centres of pressure give each segment the engine's own
    self-contact force and moment."""
    import snakejax as sj
    from snakejax.physics.collision import pairs, self_contact_forces
    from snakejax.physics.kinematics import Kinematics
    from snakejax.physics.params import Params
    from snakejax.viz.contacts import contact_forces

    system = sj.make_system(sj.WormSpec())
    s = sj.initial_state(system, clearance=-0.01, vel=[0, 0, 0, 0, 0, -0.1])
    c = contact_forces(system, jax.tree_util.tree_map(lambda x: x[..., None], s))
    k, damp = float(system.contact.stiffness), float(system.contact.damping)
    touching = np.asarray(c.ground_touching[..., 0])
    assert touching.sum() == 40  # the four bottom corners of every segment
    np.testing.assert_allclose(np.asarray(c.ground_force[..., 0])[touching], k * 0.01 + damp * 0.1, rtol=1e-4)
    assert c.pair_force.shape == (0, 1)

    spec = sj.WormSpec().with_body("solid")
    system = sj.make_system(spec)
    q = np.zeros(spec.n_joints)
    q[3] = q[4] = 1.62  # folded past the stops: the body lies over itself
    st = jax.tree_util.tree_map(lambda x: x[..., None], sj.initial_state(system, q=q, clearance=0.5))
    c = contact_forces(system, st)
    assert np.asarray(c.pair_touching).sum() >= 2
    prm = Params(system, 1)
    kin = Kinematics(prm, st)
    F, M, _ = self_contact_forces(prm, kin)
    F, M = (np.asarray(jnp.stack(x), np.float64)[..., 0] for x in (F, M))
    p = np.asarray(jnp.stack(kin.pst), np.float64)[..., 0]
    Fr, Mr = np.zeros_like(F), np.zeros_like(M)
    for n, (i, j) in enumerate(pairs(spec.n_segments)):
        f = float(c.pair_force[n, 0]) * np.asarray(c.pair_normal[:, n, 0], np.float64)
        x = np.asarray(c.pair_pos[:, n, 0], np.float64)
        Fr[:, j] += f
        Fr[:, i] -= f
        Mr[:, j] += np.cross(x - p[:, j], f)
        Mr[:, i] -= np.cross(x - p[:, i], f)
    np.testing.assert_allclose(Fr, F, atol=1e-5 * np.abs(F).max())
    np.testing.assert_allclose(Mr, M, atol=1e-5 * np.abs(M).max())


@pytest.fixture(scope="module")
def shown():
    """``snakejax.viz.show`` of lee2009's first half second, as a notebook cell shows it."""
    from snakejax.viz import show

    return show("lee2009", seconds=0.5)


def test_show_is_an_inline_offline_iframe(shown):
    html = shown._repr_html_()
    assert html.startswith("<iframe srcdoc=") and 'sandbox="allow-scripts"' in html and "&lt;script" in html
    assert shown.data["frame_count"] == math.ceil(0.5 / 0.04) + 1  # whole frames: 0.52 s
    assert not re.findall(r"\b(?:src|href)\s*=", re.sub(r'srcdoc="[^"]*"', "", html))


# -- in a real browser -------------------------------------------------------------------------

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)
try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover - the dev extra installs it
    sync_playwright = None
browser_needed = pytest.mark.skipif(
    CHROMIUM is None or sync_playwright is None,
    reason="the browser checks need Debian's chromium (apt-get install chromium) and playwright (pip install "
           "playwright); .ci/run installs both" + ("" if CHROMIUM else " [chromium missing]")
           + ("" if sync_playwright else " [playwright missing]"))
FLAGS = ["--use-angle=swiftshader", "--use-gl=angle", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield b
        b.close()


class Opened:
    """A page of the browser with every request but the page's own file refused and logged."""

    def __init__(self, browser, path):
        self.ctx = browser.new_context(viewport={"width": 900, "height": 560})
        self.url = path.resolve().as_uri()
        self.blocked, self.errors = [], []

        def route(r):
            if r.request.url == self.url:
                r.continue_()
            else:
                self.blocked.append(r.request.url)
                r.abort()

        self.ctx.route("**/*", route)
        self.page = self.ctx.new_page()
        self.page.on("console", lambda m: m.type == "error" and self.errors.append(m.text))
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.goto(self.url)
        self.page.wait_for_function("document.body.dataset.ready === '1'", timeout=60_000)

    def js(self, expr):
        return self.page.evaluate(expr)

    def pixels(self) -> np.ndarray:
        from PIL import Image

        png = self.page.locator("#view").screenshot()
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.float64)

    def close(self):
        assert not self.errors, self.errors
        assert not self.blocked, self.blocked
        self.ctx.close()


@browser_needed
def test_page_renders_plays_and_shows_the_rollouts_frames(browser, pages):
    d = _data(pages["one"])
    o = Opened(browser, pages["one"])
    v = o.js("({n: snakejaxView.frameCount, k: snakejaxView.frameIndex, com: snakejaxView.finalCom,"
             " worms: snakejaxView.worms.length, gl: !!document.querySelector('#view').getContext('webgl2')})")
    assert v["n"] == d["frame_count"] and v["k"] == 0 and v["worms"] == 1 and v["gl"]
    np.testing.assert_allclose(v["com"], d["worms"][0]["final_com"], atol=1e-6)
    first = o.pixels()
    assert first.std() > 20 and len(np.unique(first.reshape(-1, 3)[::7], axis=0)) > 50  # not a blank canvas
    k = d["frame_count"] - 6
    o.page.locator("#slider").fill(str(k))
    assert o.js("snakejaxView.frameIndex") == k
    moved = o.pixels()
    assert np.abs(moved - first).mean() > 0.5  # the slider changed the picture
    pose = o.js("snakejaxView.pose(0)")
    pos = _array(d["worms"][0]["pos"]).reshape(d["frame_count"], -1, 3)[k]
    quat = _array(d["worms"][0]["quat"]).reshape(d["frame_count"], -1, 4)[k]
    np.testing.assert_allclose([s["position"] for s in pose], pos, atol=1e-6)
    np.testing.assert_allclose([s["quaternion"] for s in pose], quat, atol=1e-6)
    np.testing.assert_allclose(o.js("snakejaxView.com"), _array(d["worms"][0]["com"]).reshape(-1, 3)[k], atol=1e-6)
    text = o.page.locator("#info").inner_text()
    assert "march" in text or "pause" in text
    assert o.js("snakejaxView.contactCount(0)") == np.diff(_array(d["worms"][0]["contact_start"], "<i4"))[k]
    o.js("snakejaxView.setFrame(0)")
    o.page.locator("#speed").select_option("0.25")
    o.page.locator("#play").click()
    o.page.wait_for_function("snakejaxView.frameIndex >= 2", timeout=20_000)
    o.page.locator("#follow").check()
    o.page.keyboard.press("Space")
    assert not o.js("snakejaxView.playing")
    o.close()


@browser_needed
def test_copies_and_compare_draw_their_worms(browser, pages):
    o = Opened(browser, pages["copies"])
    worms = o.js("snakejaxView.worms")
    assert len(worms) == 3 and [w["ghost"] for w in worms] == [False, True, True]
    o.close()
    o = Opened(browser, pages["compare"])
    worms = o.js("snakejaxView.worms")
    assert [(w["role"], w["name"]) for w in worms] == [("main", "lee2009"), ("compare", "other")]
    assert "other: " in o.page.locator("#score").inner_text()
    o.close()


@browser_needed
def test_the_notebook_iframe_renders_offline(browser, shown, tmp_path):
    host = tmp_path / "notebook.html"
    host.write_text(f"<!DOCTYPE html><html><body>{shown._repr_html_()}</body></html>", encoding="utf-8")
    url = host.resolve().as_uri()
    ctx = browser.new_context(viewport={"width": 900, "height": 700})
    blocked, errors = [], []
    ctx.route("**/*", lambda r: r.continue_() if r.request.url == url else (blocked.append(r.request.url), r.abort()))
    page = ctx.new_page()
    page.on("console", lambda m: m.type == "error" and errors.append(m.text))
    page.goto(url)
    frame = page.frame_locator("iframe")
    frame.locator("body[data-ready='1']").wait_for(state="attached", timeout=60_000)
    assert frame.locator("#frame").inner_text() == f"frame 0 / {shown.data['frame_count'] - 1}"
    assert not errors and not blocked, (errors, blocked)
    ctx.close()
