"""The live scope in a real browser: Debian's chromium, headless, driven by playwright
(one browser for the module), against real runs: ``cosim run --realtime --scope``,
``cosim hil --scope`` with the virtual rig in its own process, and ``cosim scope`` on the
HIL log and its shadow-plant replay. What the page plots is read from the page's own data
(``window.scope``), not from pixels, and compared with the run's CSV. A screenshot of
each view goes to results/scope/ (docs/images/ has copies for docs/scope.md).
"""
from __future__ import annotations

import json
import os
import re
import select
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cosim.outputs import meta_path, sibling

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(ROOT))
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
SHOTS = ROOT / "results" / "scope"


@pytest.fixture(scope="module")
def browser():
    """One chromium for the module (playwright gives each launch a new, empty profile)."""
    if not Path(CHROMIUM).exists():
        message = "no /usr/bin/chromium: make setup installs it (apt-get install chromium)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    sync_api = pytest.importorskip("playwright.sync_api")
    SHOTS.mkdir(parents=True, exist_ok=True)
    with sync_api.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


def start(*args) -> tuple[subprocess.Popen, str]:
    """A cosim command; returns once it printed the scope's address."""
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator", *map(str, args)], env=ENV, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ready, _, _ = select.select([proc.stdout], [], [], 60)
    line = proc.stdout.readline() if ready else ""
    match = re.search(r"http://\S+", line)
    if not match:
        proc.kill()
        raise AssertionError(f"no scope address: {line!r} {proc.stderr.read()}")
    return proc, match.group(0)


def open_page(browser, url: str):
    page = browser.new_page(viewport={"width": 1280, "height": 1000})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_function("() => window.scope && window.scope.ready", timeout=60_000)
    page.errors = errors
    return page


def shoot(page, name: str) -> None:
    """A screenshot of the whole page (the viewport made as tall, so that every chart draws)."""
    size = page.viewport_size
    page.set_viewport_size({"width": size["width"], "height": page.evaluate("() => document.body.scrollHeight")})
    page.wait_for_timeout(400)
    page.screenshot(path=str(SHOTS / name), full_page=True)
    page.set_viewport_size(size)


def status(page) -> dict:
    return page.evaluate("() => window.scope.state.status") or {}


def wait_status(page, ok, timeout: float = 60.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        st = status(page)
        if ok(st):
            return st
        time.sleep(0.1)
    raise AssertionError(f"the page's status never got there: {st}")


def plotted(page, chart: str) -> dict:
    return page.evaluate(f"() => window.scope.plotted({json.dumps(chart)})")


def read(path: Path):
    from fmpy.util import read_csv

    return read_csv(str(path))


def request(url: str, method: str = "GET", headers: dict | None = None, body: bytes | None = None) -> int:
    req = urllib.request.Request(url, data=body, method=method, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as exc:
        return exc.code


def check_rows(plot: dict, series: dict, log, indices=(0.1, 0.5, 0.9, 1.0)) -> None:
    """Plotted points are the run's rows: at a few of the plotted times, each series equals
    its column of the CSV (exactly: the CSV and the page both carry the doubles' repr)."""
    x = np.array(plot["data"][0], dtype=float)
    assert len(x) > 50
    for f in indices:
        i = min(len(x) - 1, int(f * (len(x) - 1)))
        row = np.flatnonzero(log["time"] == x[i])
        assert len(row) == 1, x[i]
        for k, name in enumerate(plot["names"]):
            if name in series:
                assert plot["data"][k + 1][i] == pytest.approx(series[name](log[row[0]]), rel=1e-12, abs=1e-15), \
                    (name, x[i])


# -- a real-time run ------------------------------------------------------------------------------
@pytest.mark.slow
def test_live_page_follows_a_realtime_run_and_plots_its_rows(system, browser, tmp_path):
    out = tmp_path / "run.csv"
    proc, url = start("run", system, "--stop-time", 6, "--realtime", "--parameter-set", "ABFO", "--scope", 0,
                      "--output", out)
    page = open_page(browser, url)
    st = wait_status(page, lambda s: s.get("state") == "running" and (s.get("t") or 0) > 0.5)
    assert st["stop_time"] == 6 and st["target_rtf"] == 1
    assert {"position", "error", "command", "estimates"} <= set(page.evaluate("() => window.scope.charts()"))
    assert "timing" not in page.evaluate("() => window.scope.charts()")  # a run has no rig
    page.screenshot(path=str(SHOTS / "live-run.png"))
    _pause_resume_and_pick(page)
    # the stop control refuses what a page of another origin could send
    stop = url.rstrip("/") + "/api/stop"
    assert request(stop, "POST", body=b'{"confirm": "stop"}') == 403  # no X-Cosim-Scope header
    assert request(stop, "POST", {"X-Cosim-Scope": "stop", "Origin": "http://evil.example"},
                   b'{"confirm": "stop"}') == 403
    assert request(stop, "POST", {"X-Cosim-Scope": "stop"}, b"{}") == 400  # not confirmed
    host = url.split("//")[1].split("/")[0]
    assert request(url, headers={"Host": f"evil.example:{host.split(':')[1]}"}) == 403  # DNS rebinding
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    st = wait_status(page, lambda s: s.get("state") == "completed", 20)
    assert "completed" in page.inner_text("#message") and st["t"] == 6.0
    log = read(out)
    q, q_d = (lambda r: r["plant.q"]), (lambda r: r["trajectory.q_d"])
    check_rows(plotted(page, "position"), {"trajectory.q_d": q_d, "plant.q": q}, log)
    check_rows(plotted(page, "error"), {"error_mrad": lambda r: (r["plant.q"] - r["trajectory.q_d"]) * 1e3}, log)
    check_rows(plotted(page, "command"), {"controller.u": lambda r: r["controller.u"]}, log)
    check_rows(plotted(page, "estimates"), {"controller.T_f_hat": lambda r: r["controller.T_f_hat"],
                                            "estimator.T_d_hat": lambda r: r["estimator.T_d_hat"]}, log)
    page.locator("#chart-pick_plant_q_dot").scroll_into_view_if_needed()
    page.wait_for_function("() => window.scope.plotted('pick:plant.q_dot').data[0].slice(-1)[0] === 6", timeout=40_000)
    check_rows(plotted(page, "pick:plant.q_dot"), {"plant.q_dot": lambda r: r["plant.q_dot"]}, log)
    assert page.errors == []
    shoot(page, "live-run-completed.png")
    page.close()


def _pause_resume_and_pick(page) -> None:
    """Pause freezes the display while the run goes on; resume catches up; a picked
    variable gets a chart of its own."""
    last_x = "() => { const d = window.scope.plotted('position').data[0]; return d[d.length - 1]; }"
    page.click("#pause")
    frozen, t = page.evaluate(last_x), status(page)["t"]
    page.wait_for_timeout(700)
    assert page.evaluate(last_x) == frozen and status(page)["t"] > t + 0.2
    assert page.inner_text("#pause") == "resume"
    page.click("#pause")
    page.wait_for_function(f"() => ({last_x})() > {frozen}", timeout=40_000)
    page.click("#pick")
    page.fill("#filter", "q_dot")
    assert page.is_visible('#choices input[value="plant.q_dot"]')
    assert not page.is_visible('#choices input[value="controller.u"]')  # filtered out
    page.check('#choices input[value="plant.q_dot"]')
    page.click("#pick")
    page.wait_for_function("() => window.scope.charts().includes('pick:plant.q_dot')", timeout=40_000)


def test_a_run_killed_outright_leaves_the_page_saying_so_and_no_server(system, browser, tmp_path):
    proc, url = start("run", system, "--stop-time", 60, "--realtime", "--scope", 0, "--output", tmp_path / "k.csv")
    page = open_page(browser, url)
    wait_status(page, lambda s: s.get("state") == "running" and (s.get("t") or 0) > 0.3)
    proc.kill()  # SIGKILL: no handler runs, the server learns it from its closed standard input
    proc.wait(10)
    wait_status(page, lambda s: s.get("state") == "lost", 20)
    assert "ended without saying how" in page.inner_text("#message")
    port = int(url.split(":")[2].split("/")[0])
    end = time.monotonic() + 10
    while time.monotonic() < end:  # the server is gone, its port free
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
        except OSError:
            break
        time.sleep(0.1)
    else:
        raise AssertionError("the scope's server outlived its run")
    page.close()


# -- a HIL run, stopped from the page -----------------------------------------------------------------
@pytest.fixture(scope="module")
def stopped_hil(system, browser, tmp_path_factory):
    """``cosim hil --scope`` against the virtual rig, stopped from the page after 1 s."""
    tmp = tmp_path_factory.mktemp("hil")
    rig_log, out = tmp / "rig.csv", tmp / "hil.csv"
    # the rig's watchdog at 0.5 s (the default 50 ms trips when the host stalls under load:
    # tests/test_hil.py's Rig); the page's stop control is what this checks
    rig = subprocess.Popen([sys.executable, "-m", "orchestrator", "rig", "--listen", "udp://127.0.0.1:0",
                            "--watchdog", "0.5", "--log", str(rig_log), "--once"], env=ENV, cwd=ROOT,
                           stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        line = rig.stdout.readline()
        rig_url = line.split("listening on ", 1)[1].split(" (")[0]
        proc, url = start("hil", system, "--rig", rig_url, "--parameter-set", "ABFO", "--stop-time", 300,
                          "--scope", 0, "--output", out)
        page = open_page(browser, url)
        result = _stop_from_the_page(page, proc)
        rig.wait(30)
    finally:
        if rig.poll() is None:
            rig.kill()
    yield {"out": out, "rig_log": rig_log, "page": page, **result}
    page.close()


def _stop_from_the_page(page, proc) -> dict:
    wait_status(page, lambda s: s.get("state") == "running" and (s.get("t") or 0) > 1.0)
    charts = page.evaluate("() => window.scope.charts()")
    shoot(page, "hil-live.png")
    page.click("#stop")
    assert page.is_visible("#confirm")  # asks first
    page.click("#confirm-cancel")
    assert not page.is_visible("#confirm")
    t_cancel = status(page)["t"]
    wait_status(page, lambda s: s.get("t", 0) > t_cancel)  # cancel stops nothing: the run goes on
    assert status(page)["state"] == "running"
    page.click("#stop")
    page.click("#confirm-stop")
    stdout, stderr = proc.communicate(timeout=60)
    final = wait_status(page, lambda s: s.get("state") == "interrupted", 20)
    shoot(page, "hil-stopped.png")
    return {"returncode": proc.returncode, "stdout": stdout, "stderr": stderr, "charts": charts, "final": final,
            "message": page.inner_text("#message")}


@pytest.mark.slow
def test_stop_control_ends_a_hil_run_like_ctrl_c(stopped_hil):
    r = stopped_hil
    assert r["returncode"] == 130, r["stderr"]
    assert "the rig is in its safe state" in r["stderr"] and "Traceback" not in r["stderr"]
    assert "stopped by SIGINT" in r["message"] and "130" in r["message"]
    rows = read(r["rig_log"])  # the rig's own record: the last command in force is 0 V, amplifier off
    assert rows["dac_code"][-1] == 0 and rows["enable"][-1] == 0 and rows["torque"][-1] == 0.0
    meta = json.loads(meta_path(r["out"]).read_text())
    assert meta["status"] == "interrupted" and meta["signal"] == "SIGINT"
    log = read(r["out"])  # the log is kept, readable, up to the stop
    assert 1.0 < log["time"][-1] < 300.0  # stopped, not completed


def test_hil_page_shows_the_loops_timing_as_the_report_has_it(stopped_hil):
    r = stopped_hil
    assert {"timing", "histogram", "counts", "status"} <= set(r["charts"])
    report = json.loads(sibling(r["out"], "timing.json").read_text())
    late = r["final"]["lateness"]
    # every sample passed through the page's statistics: the same percentiles as the run's report
    assert late["n"] == report["samples"]
    assert late["p99"] == pytest.approx(report["lateness_ms"]["p99"], rel=1e-9)
    assert late["max"] == pytest.approx(report["lateness_ms"]["max"], rel=1e-9)
    assert late["counts"] == report["histogram_ms"]["lateness"]
    assert r["final"]["misses"] == report["misses"] and r["final"]["lost"] == report["lost"]
    # a plotted lateness is the largest of its display bucket (5 samples at 1 kHz): no spike is hidden
    page, log = r["page"], read(r["out"])
    page.locator("#chart-timing").scroll_into_view_if_needed()  # a chart out of view is not drawn
    page.wait_for_function("() => window.scope.plotted('timing').data[0].length > 100", timeout=40_000)
    plot = plotted(page, "timing")
    k = plot["names"].index("hil.lateness")
    x, y = np.array(plot["data"][0]), np.array(plot["data"][k + 1], dtype=float)
    for i in (len(x) // 3, len(x) // 2, len(x) - 2):
        end = int(np.flatnonzero(log["time"] == x[i])[0])
        assert y[i] == pytest.approx(1e3 * log["plant.lateness"][end - 4:end + 1].max(), rel=1e-12)
    assert page.errors == []


# -- recorded runs --------------------------------------------------------------------------------------
@pytest.mark.slow
def test_recorded_hil_log_and_its_shadow_replay_overlaid(stopped_hil, browser, system, tmp_path):
    hil_log = stopped_hil["out"]
    shadow = subprocess.run([sys.executable, "-m", "orchestrator", "shadow", str(hil_log), "--system", str(system),
                             "--out", str(tmp_path / "shadow")], env=ENV, cwd=ROOT, capture_output=True, text=True,
                            timeout=120)
    assert shadow.returncode == 0, shadow.stderr
    proc, url = start("scope", hil_log, tmp_path / "shadow" / "shadow.csv")
    try:
        page = open_page(browser, url)
        _overlay_zoom_pan_pick(page, read(hil_log))
        assert page.errors == []
        page.close()
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 130


def _overlay_zoom_pan_pick(page, log) -> None:
    assert "hil.csv" in page.inner_text("#runs") and "shadow.csv" in page.inner_text("#runs")
    pos = plotted(page, "position")
    assert set(zip(pos["names"], pos["runs"])) >= {("plant.q", 0), ("trajectory.q_d", 0), ("model.q", 1)}
    t_end = float(log["time"][-1])
    assert pos["data"][0][0] == 0.0 and pos["data"][0][-1] == pytest.approx(t_end)
    shoot(page, "recorded-overlay.png")
    # zoom: drag across at most a second of the position chart; every chart follows, at full resolution
    box = page.locator("#chart-position .u-over").bounding_box()
    y, f = box["y"] + box["height"] / 2, min(0.05, 1.0 / t_end)
    page.mouse.move(box["x"] + 0.45 * box["width"], y)
    page.mouse.down()
    page.mouse.move(box["x"] + (0.45 + f) * box["width"], y, steps=5)
    page.mouse.up()
    page.wait_for_function("() => { const r = window.scope.state.range; return r && r[1] - r[0] < 0.2 * "
                           f"{t_end} }}", timeout=40_000)
    a, b = page.evaluate("() => window.scope.state.range")
    assert a == pytest.approx(0.45 * t_end, abs=0.01 * t_end) and b - a == pytest.approx(f * t_end, rel=0.2)
    page.wait_for_function("() => window.scope.plotted('command').whole", timeout=40_000)  # refetched whole
    cmd = plotted(page, "command")
    assert min(cmd["data"][0]) <= a + 0.01 and max(cmd["data"][0]) >= b - 0.01 and len(cmd["data"][0]) < 0.1 * len(log)
    check_rows(cmd, {"controller.u": lambda r: r["controller.u"]}, log)
    page.keyboard.press("ArrowRight")  # pan by a fifth of the view
    page.wait_for_function(f"() => window.scope.state.range[0] > {a + 0.1 * (b - a)}", timeout=40_000)
    a2, b2 = page.evaluate("() => window.scope.state.range")
    assert a2 - a == pytest.approx(0.2 * (b - a), rel=1e-6) and b2 - a2 == pytest.approx(b - a, rel=1e-6)
    page.click("#pick")
    page.check('#choices input[value="plant.q_dot"]')
    page.wait_for_function("() => window.scope.charts().includes('pick:plant.q_dot') && "
                           "window.scope.plotted('pick:plant.q_dot').whole", timeout=40_000)
    picked = plotted(page, "pick:plant.q_dot")
    assert picked["names"] == ["plant.q_dot"] and len(picked["data"][0]) > 10
    check_rows(picked, {"plant.q_dot": lambda r: r["plant.q_dot"]}, log)
    page.click("#pick")
    shoot(page, "recorded-zoomed.png")


# -- bad input and the token ----------------------------------------------------------------------------
def _cosim(*args, timeout=60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], env=ENV, cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def _one_line(r: subprocess.CompletedProcess, must: str) -> None:
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("cosim: error") or ": error:" in ln]
    assert r.returncode == 2 and len(lines) == 1 and must in lines[0] and "Traceback" not in r.stderr, r.stderr


def _in_process(capsys, *args) -> subprocess.CompletedProcess:
    from orchestrator.cli import run

    status = run([str(a) for a in args])
    captured = capsys.readouterr()
    return subprocess.CompletedProcess(args, status, captured.out, captured.err)


def test_bad_scope_input_is_one_line_and_exit_2_before_anything_runs(system, tmp_path, capsys):
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    port = busy.getsockname()[1]
    out = tmp_path / "never.csv"
    _one_line(_cosim("run", system, "--realtime", "--scope", port, "--output", out), "the port is in use")
    _one_line(_in_process(capsys, "hil", system, "--rig", "udp://127.0.0.1:9", "--scope", f"127.0.0.1:{port}",
                          "--output", out), "the port is in use")
    _one_line(_in_process(capsys, "run", system, "--scope", "10.11.12.13:8050"), "--scope-remote")
    _one_line(_in_process(capsys, "run", system, "--scope", "no-port"), "[HOST:]PORT")
    _one_line(_in_process(capsys, "run", system, "--scope", "nohost.invalid:8050"), "not an address of this machine")
    assert not out.exists() and not meta_path(out).exists()
    busy.close()
    (tmp_path / "table.csv").write_text('"run","status"\n1,ok\n')
    _one_line(_in_process(capsys, "scope", tmp_path / "table.csv"), "is not a run")
    _one_line(_in_process(capsys, "scope", tmp_path / "missing.csv"), "does not exist")
    _one_line(_in_process(capsys, "scope", tmp_path / "table.csv", "--port", "99999"), "[HOST:]PORT")


def test_beyond_loopback_the_page_needs_its_token(tmp_path):
    run = tmp_path / "r.csv"
    run.write_text('"time","plant.q"\n0,0\n0.001,1\n')
    proc, url = start("scope", run, "--port", "0.0.0.0:0", "--remote")
    try:
        token = url.split("token=")[1]
        bare = "http://127.0.0.1:" + url.split(":")[2].split("/")[0] + "/"
        assert request(bare) == 403 and request(bare + "api/info") == 403
        assert request(bare + "?token=wrong") == 403
        assert request(url) == 200 and request(bare + f"api/info?token={token}") == 200
        assert request(bare + "api/info", headers={"Cookie": f"cosim_scope_token={token}"}) == 200
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 130
