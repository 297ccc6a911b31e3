#!/usr/bin/env bash
# Render a recording in rerun's native viewer, headless, to a PNG (e.g. the README picture).
#
#   tools/screenshot.sh RUN.rrd [OUT.png] [WIDTHxHEIGHT]      (defaults: docs/viewer.png, 1600x1000)
#
# Needs a Vulkan driver; in a container without a GPU, Mesa's software rasterizer (lavapipe):
#   apt-get install -y mesa-vulkan-drivers
# The viewer runs with --headless on a free port; the SDK's experimental ViewerClient opens the file,
# puts the time cursor at the end of sim_time, waits for the views to fill, and saves the screenshot.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
rrd="${1:?usage: tools/screenshot.sh RUN.rrd [OUT.png] [WIDTHxHEIGHT]}"
out="${2:-$here/docs/viewer.png}"
size="${3:-1600x1000}"
py="${PYTHON:-$here/.venv/bin/python}"
[ -x "$py" ] || py=python3
[ -f "$rrd" ] || { echo "screenshot.sh: no such file: $rrd" >&2; exit 2; }
mkdir -p "$(dirname "$out")"
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
exec "$py" - "$rrd" "$out" "$size" <<'PY'
import socket, subprocess, sys, time
from pathlib import Path

rrd, out, size = Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve(), sys.argv[3]
with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
import os, tempfile
import rerun_cli                                         # the viewer binary shipped with rerun-sdk
exe = os.environ.get("RERUN_CLI_PATH") or os.path.join(os.path.dirname(rerun_cli.__file__), "rerun")
env_log = open(os.path.join(tempfile.gettempdir(), "cosim-screenshot-viewer.log"), "w")
viewer = subprocess.Popen([exe, "--headless", "--port", str(port), "--window-size", size,
                           "--hide-welcome-screen"], stdout=env_log, stderr=subprocess.STDOUT)
try:
    from rerun.chunk import RrdReader
    from rerun.experimental import ViewerClient
    end = None
    for chunk in RrdReader(rrd).stream():                   # last sim_time in the file
        if not chunk.is_static and "sim_time" in chunk.timeline_names:
            import pyarrow as pa
            col = chunk.to_record_batch().column("sim_time").cast(pa.int64())
            m = pa.compute.max(col).as_py()
            end = m if end is None or (m is not None and m > end) else end
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    for _ in range(100):
        try:
            client = ViewerClient.connect(url)
            client.get_state()
            break
        except Exception:
            if viewer.poll() is not None:
                sys.exit(f"screenshot.sh: the viewer exited (code {viewer.returncode}); see {env_log.name}")
            time.sleep(0.2)
    else:
        sys.exit(f"screenshot.sh: could not reach the viewer at {url}")
    client.open(str(rrd))
    time.sleep(2.0)
    if end is not None:
        import numpy as np
        client.set_time("sim_time", duration=np.timedelta64(int(end), "ns"), play_state="paused")
    time.sleep(6.0)                                      # let the views load and the notifications fade
    client.save_screenshot(str(out))
    print(f"saved {out}")
finally:
    viewer.terminate()                                   # the viewer this script started
    try:
        viewer.wait(timeout=10)
    except subprocess.TimeoutExpired:
        viewer.kill()
PY
