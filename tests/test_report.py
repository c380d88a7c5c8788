"""The HTML report: what it counts and expects, and that it loads whole in headless Chromium with
no network, no broken image and no console error (driven over the DevTools protocol)."""

import base64
import dataclasses
import json
import re
import shutil
import subprocess
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from puffin4m.cli import main
from puffin4m.engine import tables
from puffin4m.engine.config import load_config
from puffin4m.engine.layout import Layout
from puffin4m.engine.stage import Inputs
from puffin4m.geometry.terms import load_vocabulary
from puffin4m.imaging import synth
from puffin4m.imaging.panorama_io import write_image
from puffin4m.inspect import report
from puffin4m.pipeline import context, run_stage
from puffin4m.pipeline import run as run_pipeline

try:
    import websocket  # websocket-client, of the test extra
except ImportError:
    websocket = None

CONFIG = """
seed = 3
[pipeline]
chunk_digits = 1
[ingest]
min_height = 64
[render]
width = 128
height = 96
min_views = 6
max_views = 6
cross_view_targets = 2
photography_groups = 1
photography_neighbours = 2
[split]
heldout_fraction = 0.0
"""
SCREENSHOT = Path("/tmp/puffin4m-report.png")


def caption_row(view_id, pass_name, status, text=None, reason=None, raw=None):
    row = {name: None for name in tables.CAPTIONS.names}
    row.update(view_id=view_id, status=status, text=text, reason=reason, raw_answer=raw, attempts=1)
    row["pass"] = pass_name
    return row


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A small pipeline run (two panoramas and a broken file), with a captions table and an
    alignment table beside it."""
    root = tmp_path_factory.mktemp("report")
    panoramas, out = root / "panoramas", root / "out"
    panoramas.mkdir()
    write_image(panoramas / "room.jpg", synth.to_srgb8(synth.room(256, 0)))
    write_image(panoramas / "outdoor.png", synth.to_srgb8(synth.outdoor(256, 1)))
    (panoramas / "notes.png").write_text("not a picture")
    (root / "config.toml").write_text(CONFIG)
    config = load_config(root / "config.toml")
    run_pipeline(context(out, config, inputs=Inputs(pano_dir=panoramas)))
    views = tables.read_table(Layout(out).render_table("labels")).column("view_id").to_pylist()
    rows = [
        caption_row(v, "caption", "ok", text="A room with " + "grey walls " * (i + 1))
        for i, v in enumerate(views)
    ]
    rows += [
        caption_row(
            views[0],
            "reasoning",
            "failed",
            reason=f"names the wrong roll term '{term}' (expected 'near level shot')",
            raw=f"It is a {term}.",
        )
        for term in ("large clockwise Dutch angle", "small clockwise Dutch angle")
    ]
    tables.write_table(Layout(out).captions_table, rows, tables.CAPTIONS)
    (upright, flat) = Layout(out).panoramas()
    tables.write_table(
        Layout(out).alignments_table,
        [
            {
                "pano_id": upright.pano_id,
                "path": upright.path,
                "status": "ok",
                "tilt": 0.05,
                "confidence": 0.93,
            },
            {
                "pano_id": flat.pano_id,
                "path": flat.path,
                "status": "no_structure",
                "reason": "too few lines",
                "confidence": 0.1,
            },
        ],
        tables.ALIGNMENTS,
    )
    return out, config, views


@pytest.fixture(scope="module")
def gathered(dataset):
    out, config, _ = dataset
    return report.gather(out, config, count=8)


def test_uniform_shares_follow_the_overlap_with_the_range():
    edges = np.array([-90.0, -45.0, -20.0, 0.0, 45.0, 90.0])
    shares = report.uniform_shares(edges[:-1], edges[1:], -45.0, 45.0)
    np.testing.assert_allclose(shares, [0.0, 25 / 90, 20 / 90, 45 / 90, 0.0])
    np.testing.assert_array_equal(
        report.uniform_shares(edges[:-1], edges[1:], 10.0, 10.0), [0, 0, 0, 1, 0]
    )


def test_expected_term_cells_of_the_puffin_ranges():
    vocabulary = load_vocabulary("paper")
    ranges = {"roll": (-45.0, 45.0), "pitch": (-45.0, 45.0), "vfov": (20.0, 105.0)}
    expected = report.expected_term_cells(8100, vocabulary, ranges)
    assert expected.shape == (4, 5, 5) and expected.sum() == pytest.approx(8100)
    near_level = vocabulary.words("roll").index("near level shot")
    close_up = vocabulary.words("vfov").index("close-up")
    # roll and pitch [-5, 5] are 10 of 90 degrees each, close-up [20, 35) 15 of 85
    assert expected[close_up, near_level, near_level] == pytest.approx(8100 / 81 * 15 / 85)


def test_term_cell_counts_put_each_view_in_its_cell():
    vocabulary = load_vocabulary("paper")
    label = {
        "roll_term": "small clockwise Dutch angle",
        "pitch_term": "large tilt-down",
        "vfov_term": "wide-angle",
    }
    counts = report.term_cell_counts([label, label, {**label, "vfov_term": "close-up"}], vocabulary)
    assert counts.sum() == 3
    cell = (
        vocabulary.words("vfov").index("wide-angle"),
        vocabulary.words("roll").index(label["roll_term"]),
        vocabulary.words("pitch").index(label["pitch_term"]),
    )
    assert counts[cell] == 2


def test_failures_are_grouped_by_reason_without_file_names():
    status = [
        {"path": f"/data/p{i}.jpg", "status": "failed", "reason": f"/data/p{i}.jpg: not 2:1"}
        for i in range(4)
    ]
    status += [
        {
            "path": "/data/hole.jpg",
            "status": "ok",
            "reason": None,
            "views_invalid": 2,
            "sets_invalid": 1,
        }
    ]
    assert report.panorama_failures(status) == [
        {
            "reason": "not 2:1",
            "count": 4,
            "examples": ["/data/p0.jpg", "/data/p1.jpg", "/data/p2.jpg"][: report.EXAMPLES],
        },
        {
            "reason": "view not written: too many missing pixels",
            "count": 2,
            "examples": ["/data/hole.jpg", "/data/hole.jpg"],
        },
        {
            "reason": "pair or group not written: too many missing pixels",
            "count": 1,
            "examples": ["/data/hole.jpg"],
        },
    ]


def test_report_data_of_a_run(dataset, gathered):
    _, _, views = dataset
    data = gathered
    stages = {row["stage"]: row for row in data["stages"]}
    assert {"ingest", "render", "render outputs", "split", "shards", "caption", "align"} <= set(
        stages
    )
    assert stages["render outputs"]["details"].startswith(
        f"views {len(views)}, views not written 0, pairs 4, groups 2"
    )
    assert stages["caption"]["details"] == "ok 12, failed 2"  # pipeline.status, all passes
    (failure,) = data["failures"]
    assert failure["count"] == 1 and failure["examples"][0].endswith("notes.png")
    assert "notes.png" not in failure["reason"]
    (rejected,) = data["captions"]["failures"]  # two reasons that differ only in the terms quoted
    assert rejected["count"] == 2 and rejected["reason"].startswith(
        "reasoning: names the wrong roll term"
    )
    assert data["captions"]["statuses"] == [
        {"pass": "caption", "ok": 12, "failed": 0, "pending": 0},
        {"pass": "reasoning", "ok": 0, "failed": 2, "pending": 0},
    ]
    assert [g["reason"] for g in data["alignment"]["failures"]] == ["no_structure: too few lines"]
    assert [sheet["name"] for sheet in data["sheets"]] == ["single", "cross_view", "photography"]


def test_report_refuses_a_config_with_another_vocabulary(dataset):
    out, config, _ = dataset
    other = dataclasses.replace(
        config, render=dataclasses.replace(config.render, vocabulary="content")
    )
    with pytest.raises(ValueError, match="vocabulary"):
        report.gather(out, other)


def test_report_references_nothing_outside_itself(gathered):
    page = report.render_html(gathered)
    links = re.findall(r'(?:src|href)="([^"]*)"', page)
    assert links and all(link.startswith(("data:", "#")) for link in links)
    assert not re.search(r"https?://", page)
    for section, _ in report.SECTIONS:
        assert f'<section id="{section}">' in page


def test_report_before_anything_is_rendered(tmp_path):
    panoramas = tmp_path / "panoramas"
    panoramas.mkdir()
    (panoramas / "notes.png").write_text("not a picture")
    run_stage("ingest", tmp_path / "out", load_config(), inputs=Inputs(pano_dir=panoramas))
    data = report.gather(tmp_path / "out", load_config())
    assert data["cameras"] is data["alignment"] is data["captions"] is None
    assert data["sheets"] == [] and data["failures"][0]["count"] == 1
    assert "No views rendered yet." in report.render_html(data)


# --- headless Chromium over the DevTools protocol ----------------------------------------------

CHECKS = """({
  sections: [...document.querySelectorAll('section')].map(s => s.id),
  images: [...document.images].map(i => ({alt: i.alt, complete: i.complete,
                                          width: i.naturalWidth, height: i.naturalHeight}))
})"""


class Chromium:
    """A headless Chromium and its first page, driven over the DevTools protocol."""

    def __init__(self, executable: str, profile: Path):
        self.process = subprocess.Popen(
            [
                executable,
                "--headless=new",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--disable-extensions",
                "--window-size=1280,900",
                f"--user-data-dir={profile}",
                "--remote-debugging-port=0",
                "about:blank",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        port = self._port(profile / "DevToolsActivePort")
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as answer:
            page = next(t for t in json.load(answer) if t["type"] == "page")
        self.socket = websocket.create_connection(
            page["webSocketDebuggerUrl"], timeout=60, suppress_origin=True
        )
        self.events: list[dict] = []
        self.calls = 0

    def _port(self, path: Path, timeout: float = 30.0) -> int:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if path.is_file() and path.read_text().strip():
                return int(path.read_text().split()[0])
            if self.process.poll() is not None:
                raise RuntimeError(f"chromium exited with {self.process.returncode}")
            time.sleep(0.05)
        raise TimeoutError("chromium did not open its DevTools port")

    def call(self, method: str, **params) -> dict:
        """Send a command and wait for its answer; events that come first are kept."""
        self.calls += 1
        self.socket.send(json.dumps({"id": self.calls, "method": method, "params": params}))
        while True:
            message = json.loads(self.socket.recv())
            if message.get("id") == self.calls:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message["result"]
            self.events.append(message)

    def wait_for(self, event: str) -> None:
        while not any(e.get("method") == event for e in self.events):
            self.events.append(json.loads(self.socket.recv()))

    def close(self) -> None:
        self.socket.close()
        self.process.terminate()
        self.process.wait(timeout=30)

    def open(self, url: str) -> dict:
        """Load a page offline; what it holds, the errors it logged and the URLs it requested."""
        for domain in ("Runtime", "Log", "Page", "Network"):
            self.call(f"{domain}.enable")
        self.call(
            "Network.emulateNetworkConditions",
            offline=True,
            latency=0,
            downloadThroughput=-1,
            uploadThroughput=-1,
        )
        self.events.clear()
        self.call("Page.navigate", url=url)
        self.wait_for("Page.loadEventFired")
        state = self.call("Runtime.evaluate", expression=CHECKS, returnByValue=True)["result"][
            "value"
        ]
        self.call("Runtime.evaluate", expression="0")  # drains events logged during the checks
        errors = [
            e["params"]
            for e in self.events
            if e.get("method") == "Runtime.exceptionThrown"
            or (
                e.get("method") == "Runtime.consoleAPICalled"
                and e["params"]["type"] in ("error", "assert")
            )
            or (e.get("method") == "Log.entryAdded" and e["params"]["entry"]["level"] == "error")
        ]
        requests = [
            e["params"]["request"]["url"]
            for e in self.events
            if e.get("method") == "Network.requestWillBeSent"
        ]
        return {**state, "errors": errors, "requests": requests}

    def screenshot(self, path: Path) -> None:
        size = self.call("Page.getLayoutMetrics")["cssContentSize"]
        shot = self.call(
            "Page.captureScreenshot",
            format="png",
            captureBeyondViewport=True,
            clip={"x": 0, "y": 0, "width": size["width"], "height": size["height"], "scale": 1},
        )
        path.write_bytes(base64.b64decode(shot["data"]))


@pytest.fixture
def chromium(tmp_path):
    executable = shutil.which("chromium") or shutil.which("chromium-browser")
    if executable is None:
        pytest.skip("chromium is not installed (Debian: apt-get install chromium)")
    if websocket is None:
        pytest.skip("websocket-client is not installed (the test extra)")
    browser = Chromium(executable, tmp_path / "profile")
    yield browser
    browser.close()


def test_report_loads_whole_offline_in_chromium(dataset, chromium, tmp_path):
    out, _, _ = dataset
    page = tmp_path / "report.html"
    result = CliRunner().invoke(
        main,
        [
            "report",
            str(out),
            "--out",
            str(page),
            "--n",
            "12",
            "--config",
            str(out.parent / "config.toml"),
        ],
    )
    assert result.exit_code == 0, result.output
    loaded = chromium.open(page.as_uri())
    chromium.screenshot(SCREENSHOT)
    assert loaded["sections"] == [section for section, _ in report.SECTIONS]
    assert len(loaded["images"]) == 8  # cameras, terms, upsampling, alignment, captions, 3 sheets
    assert all(i["complete"] and i["width"] > 0 and i["height"] > 0 for i in loaded["images"])
    assert loaded["errors"] == []
    assert all(url.startswith(("file:", "data:")) for url in loaded["requests"])


def test_chromium_check_sees_broken_pages(chromium, tmp_path):
    page = tmp_path / "broken.html"
    page.write_text(
        '<html><body><section id="a"></section><img src="missing.png" alt="m">'
        '<img src="https://example.invalid/x.png" alt="n">'
        '<script>console.error("boom")</script></body></html>'
    )
    loaded = chromium.open(page.as_uri())
    assert loaded["sections"] == ["a"]
    assert [i["width"] for i in loaded["images"]] == [0, 0]
    assert any(e.get("type") == "error" for e in loaded["errors"])
    assert any(url.startswith("https:") for url in loaded["requests"])


def test_tone_mapping_tiles_show_each_float_panorama_beside_its_stored_exposure(tmp_path):
    panoramas, out = tmp_path / "panoramas", tmp_path / "out"
    panoramas.mkdir()
    write_image(panoramas / "sky.exr", synth.outdoor(256, 2))
    write_image(panoramas / "room.jpg", synth.to_srgb8(synth.room(256, 0)))
    (tmp_path / "config.toml").write_text(CONFIG)
    config = load_config(tmp_path / "config.toml")
    run_stage("ingest", out, config, inputs=Inputs(pano_dir=panoramas))
    (tile,) = report.tonemap_section(out, config)
    assert tile["name"] == "sky.exr" and tile["src"].startswith("data:image/jpeg;base64,")
    assert re.fullmatch(r"\d+ / \d+", tile["stored"]) and re.fullmatch(r"\d+ / \d+", tile["mapped"])
    (panoramas / "sky.exr").unlink()  # the source is gone: nothing to show
    assert report.tonemap_section(out, config) is None
