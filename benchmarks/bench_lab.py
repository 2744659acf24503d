"""What one change of a field costs in `quadlab lab`, against the bare simulation it runs.

Times, in the same run (median of --repeat):

* the bare flight: ``quadlab.simulate`` of the experiment (the compiled core);
* the lab's callback as a function (:func:`quadlab.lab.compute.evaluate`: parse the
  fields, fly, step metrics, the three figures, the margins of every loop);
* the same callback through Dash's endpoint in process (Flask's test client: Dash's
  dispatch and JSON encoding of the figures included);
* the same over HTTP on 127.0.0.1 to the werkzeug server ``quadlab lab`` runs.

Each is printed as a ratio to the bare flight; the lab's budget is 200 ms from a key to
the redrawn page (docs/lab.md gives the browser's round trip, measured in
tests/test_lab.py).

    python benchmarks/bench_lab.py [--repeat 30] [--experiment z-step]
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import threading
import time
import urllib.request

from quadlab import simulate
from quadlab.lab import compute, create_app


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


def _body(spec, values) -> dict:
    outs = [("lab-response", "figure"), ("lab-commands", "figure"), ("lab-bode", "figure"),
            ("lab-metrics", "children"), ("lab-message", "children")]
    ids = compute.field_ids(spec)
    return {"output": ".." + "...".join(f"{i}.{p}" for i, p in outs) + "..",
            "outputs": [{"id": i, "property": p} for i, p in outs],
            "inputs": [{"id": i, "property": "value", "value": values[i]} for i in ids]
            + [{"id": "lab-frame", "property": "value", "value": "ENU"},
               {"id": "lab-actuators", "property": "value", "value": "ideal"},
               {"id": "lab-loop", "property": "value", "value": spec.tunable[0]}],
            "state": [], "changedPropIds": [f"{ids[0]}"]}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--scenario", default="thesis")
    ap.add_argument("--experiment", default="z-step")
    args = ap.parse_args(argv)

    spec = compute.load_spec(args.scenario, args.experiment)
    values = compute.initial_values(spec)
    first = compute.field_ids(spec)[0]
    changed = {**values, first: values[first] * 1.5}
    app = create_app(args.scenario, args.experiment)
    client = app.server.test_client()
    body = _body(spec, changed)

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

    try:
        t = _medians_ms({"bare": lambda: simulate(spec.scenario),
                         "callback": lambda: compute.evaluate(spec, changed),
                         "endpoint": dash_endpoint, "http": http}, args.repeat)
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


if __name__ == "__main__":
    main()
