"""What one change of a field costs in `quadlab lab`, against the bare simulation it runs.

Times, in the same run (median of --repeat):

* the bare flight: ``quadlab.simulate`` of the experiment (the compiled core);
* the lab's callback as a function (:func:`quadlab.lab.compute.evaluate`: parse the
  fields, fly, step metrics, the three figures, the margins of every loop);
* the same callback through Dash's endpoint in process (Flask's test client: Dash's
  dispatch and JSON encoding of the figures included);
* the same over HTTP on 127.0.0.1 to the werkzeug server ``quadlab lab`` runs.

Each is printed as a ratio to the bare flight; the lab's budget is 200 ms from a key to
the redrawn page.

``--browser N`` also types N single-key changes of ``Kp`` of z into the page in headless
Chromium (Debian's chromium and chromium-driver, as tests/conftest.py's fixture) and
prints, from the key's ``input`` event (``performance.now()``): the request sent, its
answer, the new metrics in the page, all three figures redrawn (``plotly_afterplot``);
medians and ranges, and the figures' redraw as a ratio to the server's answer.

    python benchmarks/bench_lab.py [--repeat 30] [--experiment z-step] [--browser 15]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import statistics
import tempfile
import threading
import time
import urllib.request

from quadlab import simulate
from quadlab.lab import compute, create_app
from quadlab.lab.app import update_request


def _medians_ms(fns: dict, repeat: int) -> dict[str, float]:
    """Median time of each function, in ms, the calls interleaved (each round calls every
    function once) so that a burst of load on a shared machine hits them alike.
    """
    for fn in fns.values():
        fn()  # warm
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeat):
        for key, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[key].append(time.perf_counter() - t0)
    return {k: 1e3 * statistics.median(v) for k, v in times.items()}


_WATCH = """
window.__lab = {input: [], metrics: [], plots: {}};
new MutationObserver(() => window.__lab.metrics.push(performance.now()))
    .observe(document.getElementById('lab-metrics'), {subtree: true, childList: true,
                                                      characterData: true});
for (const id of ['lab-response', 'lab-commands', 'lab-bode']) {
    window.__lab.plots[id] = [];
    document.getElementById(id).querySelector('.js-plotly-plot')
        .on('plotly_afterplot', () => window.__lab.plots[id].push(performance.now()));
}
document.getElementById('gain-z-kp').addEventListener('input',
    () => window.__lab.input.push(performance.now()));
"""
_REQUESTS = ("return performance.getEntriesByType('resource').filter(e => e.name.includes("
             "'_dash-update-component')).map(e => [e.startTime, e.responseEnd]);")


def _wait(predicate, timeout: float = 30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    raise TimeoutError("the page did not change")


def browser_round_trips(driver, url: str, rounds: int) -> list[tuple[float, ...]]:
    """``rounds`` single-key changes of the z loop's Kp in the lab page at ``url``; per
    change, ms from the key to: the request sent, answered, the metrics shown, the three
    figures redrawn.
    """
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    driver.get(url)
    _wait(lambda: driver.execute_script(
        "return document.querySelectorAll('.js-plotly-plot').length === 3"))
    time.sleep(0.5)
    driver.execute_script(_WATCH)
    box = driver.find_element(By.ID, "gain-z-kp")
    shown = lambda: driver.find_element(By.ID, "metric-z-overshoot_pct").text  # noqa: E731
    out = []
    for k in range(rounds):
        before = shown()
        box.send_keys(Keys.CONTROL, "a")
        box.send_keys(str(3 + k % 7))  # one key: one input event, one callback
        _wait(lambda before=before: shown() != before)
        time.sleep(0.4)  # the figures after the metrics
        lab = driver.execute_script("return window.__lab;")
        t_in = lab["input"][-1]
        drawn = max(min(t for t in v if t > t_in) for v in lab["plots"].values())
        sent, answered = min((r for r in driver.execute_script(_REQUESTS) if r[0] > t_in),
                             key=lambda r: r[0])
        metrics = min(t for t in lab["metrics"] if t > t_in)
        out.append((sent - t_in, answered - t_in, metrics - t_in, drawn - t_in))
    return out


def _chromium():
    """Headless Chromium driven by Selenium, with tests/conftest.py's flags."""
    from selenium import webdriver

    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium") or shutil.which("chromium-browser") or ""
    profile = tempfile.mkdtemp(prefix="quadlab-bench-chromium-")
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage",
                 "--window-size=1400,1000", f"--user-data-dir={profile}"):
        opts.add_argument(flag)
    service = webdriver.ChromeService(executable_path=shutil.which("chromedriver") or "")
    return webdriver.Chrome(options=opts, service=service), profile


def _print_browser(rounds: list[tuple[float, ...]], load: tuple[float, float]) -> None:
    print(f"browser round trip, headless Chromium, {len(rounds)} single-key changes of Kp "
          f"of z, load average {load[0]:.1f} -> {load[1]:.1f}; ms from the key:")
    names = ("request sent", "its answer arrived", "new metrics shown",
             "all three figures redrawn")
    for i, name in enumerate(names):
        col = [r[i] for r in rounds]
        print(f"  {name:28s} {statistics.median(col):6.0f} ms median "
              f"({min(col):.0f}-{max(col):.0f})")
    redraw = statistics.median(r[3] - r[1] for r in rounds)
    answer = statistics.median(r[1] for r in rounds)
    print(f"  the figures' redraw after the answer: {redraw:.0f} ms, {redraw / answer:.2f}x "
          f"the key-to-answer time; budget 200 ms: "
          f"{'within' if statistics.median(r[3] for r in rounds) < 200 else 'OVER'}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--scenario", default="thesis")
    ap.add_argument("--experiment", default="z-step")
    ap.add_argument("--browser", type=int, default=0, metavar="N",
                    help="also N key changes in headless Chromium (the z loop's Kp)")
    args = ap.parse_args(argv)

    spec = compute.load_spec(args.scenario, args.experiment)
    values = compute.initial_values(spec)
    first = compute.field_ids(spec)[0]
    changed = {**values, first: values[first] * 1.5}
    app = create_app(args.scenario, args.experiment)
    client = app.server.test_client()
    body = update_request(spec, changed, loop=spec.tunable[0],
                          changed=f"{compute.field_ids(spec)[0]}.value")

    def dash_endpoint() -> None:
        resp = client.post("/_dash-update-component", json=body)
        assert resp.status_code == 200, resp.data[:300]

    size = len(client.post("/_dash-update-component", json=body).data)

    from werkzeug.serving import make_server

    logging.getLogger("werkzeug").setLevel(logging.WARNING)
    server = make_server("127.0.0.1", 0, app.server, threaded=True)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{server.server_port}/_dash-update-component"
    data = json.dumps(body).encode()

    def http() -> None:
        req = urllib.request.Request(url, data=data,
                                     headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=30) as resp:
            assert resp.status == 200
            resp.read()

    rounds: list[tuple[float, ...]] = []
    load = (0.0, 0.0)
    try:
        t = _medians_ms({"bare": lambda: simulate(spec.scenario),
                         "callback": lambda: compute.evaluate(spec, changed),
                         "endpoint": dash_endpoint, "http": http}, args.repeat)
        if args.browser:
            driver, profile = _chromium()
            load0 = os.getloadavg()[0]
            try:
                rounds = browser_round_trips(driver, f"http://127.0.0.1:{server.server_port}/",
                                             args.browser)
            finally:
                driver.quit()
                shutil.rmtree(profile, ignore_errors=True)
            load = (load0, os.getloadavg()[0])
    finally:
        server.shutdown()
        thread.join(timeout=10)
    bare, callback, endpoint, over_http = t["bare"], t["callback"], t["endpoint"], t["http"]

    print(f"quadlab lab, {args.scenario} / {args.experiment}, loops {', '.join(spec.loops)}; "
          f"median of {args.repeat}, interleaved")
    print(f"  bare flight (quadlab.simulate)          {bare:8.2f} ms   1.00x")
    print(f"  lab callback (compute.evaluate)         {callback:8.2f} ms "
          f"{callback / bare:6.2f}x the bare flight")
    print(f"  Dash endpoint, in process               {endpoint:8.2f} ms "
          f"{endpoint / bare:6.2f}x the bare flight ({size / 1e3:.0f} kB answer)")
    print(f"  Dash endpoint over HTTP (127.0.0.1)     {over_http:8.2f} ms "
          f"{over_http / bare:6.2f}x the bare flight; budget 200 ms: "
          f"{'within' if over_http < 200 else 'OVER'}")
    if rounds:
        _print_browser(rounds, load)


if __name__ == "__main__":
    main()
