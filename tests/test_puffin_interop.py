"""Our Puffin-Und, Puffin-Gen and Puffin export, read by the released code of Puffin and
GeoCalib; and `eval und --compat puffin`, scored as Puffin's released scorer scores.

The `upstream_*` functions and classes below are faithful copies of the reading logic of the
released scripts (the model, tokenizer, pixel processing and multi-GPU parts left out, the
reads kept as they are):

- KangLiao929/Puffin `scripts/evaluation/generation.py`, commit
  6a0ae61b5e79caa1d2119a31311ece7170022cc7: `TestDataset` and the name each image is saved as.
- KangLiao929/Puffin `scripts/evaluation/understanding.py`, commit
  6a0ae61b5e79caa1d2119a31311ece7170022cc7: `TestDataset` and the record kept per image.
- KangLiao929/Puffin `scripts/siclib/eval/eval_understanding.py`, the scorer that
  `documents/EVALUATION.md` of commit 2802af55ba873ec4503d4f6c9085d54cd16c32de runs
  (`python -m siclib.eval.eval_understanding --input_json ... --gt_csv Puffin-Und/cameras.csv`):
  `extract_params`, `write_predictions_csv`, `evaluate_from_csv` (the metrics it prints).
- cvg/GeoCalib `siclib/utils/tools.py`, commit 02ca0d4a822bed90edd4db62564cffcd30d44b65:
  `compute_recall`, `compute_auc`, `AUCMetric.compute` (which the scorer calls);
  `siclib/utils/conversions.py`, same commit: `fov2focal`.
- cvg/GeoCalib `siclib/datasets/simple_dataset.py`, commit
  53aac4956f42a2b0a34939ab6da33373dc593f1b: `load_csv`, which reads `<dataset_dir>/cameras.csv`
  with the generated images for Puffin's `scripts/siclib/eval/eval_generation.py` (commit
  2802af55ba873ec4503d4f6c9085d54cd16c32de: `test_csv: ${.dataset_dir}/cameras.csv`,
  `test_img_dir` the generation output), and `<dataset_dir>/images.csv` with `images/` for
  GeoCalib's benchmark scripts (`siclib/eval/lamar2k.py`, commit 02ca0d4a...).
- KangLiao929/Puffin `src/datasets/base_datasets.py`, `src/datasets/generation/caption_datasets.py`
  and `src/datasets/understanding/caption_datasets.py`, commit
  6a0ae61b5e79caa1d2119a31311ece7170022cc7: what each of the six training loaders reads
  (`_load_data`, `_read_image`, `_read_json`, `_read_camera`, `_process_camera`, the
  `<think>` extraction), configured as `configs/datasets/basic/*.py` of that commit configure them.
"""

import copy
import csv
import json
import math
import os
import re
from glob import glob
from pathlib import Path

import cv2
import numpy as np
import pytest

pd = pytest.importorskip("pandas")
torch = pytest.importorskip("torch")
from conftest import cli  # noqa: E402
from PIL import Image  # noqa: E402
from test_benchmarks import CONFIG, make_out  # noqa: E402

from puffin4m import pipeline  # noqa: E402
from puffin4m.benchmarks import build, puffin_compat  # noqa: E402
from puffin4m.engine import tables  # noqa: E402
from puffin4m.engine.layout import Layout  # noqa: E402
from puffin4m.geometry.perspective_fields import perspective_field  # noqa: E402
from puffin4m.outputs.puffin import export_puffin  # noqa: E402
from puffin4m.pipeline import run_stage  # noqa: E402
from puffin4m.stages import shards  # noqa: E402
from puffin4m.text import formats  # noqa: E402

# ---- faithful copies of the released reading logic -------------------------------------------


class UpstreamGenerationTestDataset:
    """Puffin scripts/evaluation/generation.py (6a0ae61b): TestDataset."""

    def __init__(self, prompt_path, camera_path=None, image_size=512):
        self.prompt_path = prompt_path
        self.camera_path = camera_path
        self.image_size = image_size
        self.prompt_path = sorted(glob(f"{self.prompt_path}/*.json"))
        if self.camera_path is not None:
            self.camera_path = sorted(glob(f"{self.camera_path}/*.pt"))

    def __len__(self):
        return len(self.prompt_path)

    def _process_camera(self, camera):
        cam_values = camera / (math.pi / 2)
        return cam_values

    def __getitem__(self, idx):
        with open(self.prompt_path[idx]) as f:
            data_sample = json.load(f)
        sample_id = os.path.basename(self.prompt_path[idx]).replace(".json", "")
        data_sample.update(sample_id=sample_id)
        if self.camera_path is not None:
            camera = torch.load(self.camera_path[idx])
            data_sample["camera"] = self._process_camera(camera)
        else:
            data_sample["camera"] = None
        return data_sample


def upstream_generated_image_path(output, data_sample):
    """Puffin scripts/evaluation/generation.py (6a0ae61b): where each generated image is saved."""
    return f"{output}/{data_sample['sample_id']}.png"


class UpstreamUnderstandingTestDataset:
    """Puffin scripts/evaluation/understanding.py (6a0ae61b): TestDataset, the read only."""

    def __init__(self, image_dir, image_size=512):
        self.image_dir = image_dir
        self.image_size = image_size
        self.data = sorted(glob(f"{image_dir}/*"))

    def __len__(self):
        return len(self.data)

    def __getitem__(self, idx):
        image_path = copy.deepcopy(self.data[idx])
        image = Image.open(image_path).convert("RGB")
        return dict(id=os.path.basename(image_path), size=image.size)


def upstream_extract_params(caption: str):
    """Puffin scripts/siclib/eval/eval_understanding.py (2802af55): extract_params."""
    pattern = re.compile(
        r"([+-]?\d+\.\d+)\s*,\s*"
        r"([+-]?\d+\.\d+)\s*,\s*"
        r"([+-]?\d+\.\d+)"
    )
    m = pattern.search(caption)
    if not m:
        return 0.0, 0.0, 0.9163
    return float(m.group(1)), float(m.group(2)), float(m.group(3))


def upstream_write_predictions_csv(input_json, pred_csv, suffix, width, height):
    """Puffin scripts/siclib/eval/eval_understanding.py (2802af55): write_predictions_csv."""
    records = json.loads(input_json.read_text(encoding="utf-8"))
    with open(pred_csv, "w", newline="", encoding="utf-8") as fout:
        writer = csv.DictWriter(
            fout, fieldnames=["fname", "roll", "pitch", "vfov", "width", "height"]
        )
        writer.writeheader()
        for item in records:
            id_str = item.get("id")
            caption = item.get("output_text", "")
            if not id_str:
                continue
            roll, pitch, vfov = upstream_extract_params(caption)
            fname = f"{Path(id_str).stem}.{suffix}"
            writer.writerow(
                {
                    "fname": fname,
                    "roll": f"{roll:.6f}",
                    "pitch": f"{pitch:.6f}",
                    "vfov": f"{vfov:.6f}",
                    "width": width,
                    "height": height,
                }
            )


def upstream_compute_recall(errors):
    """GeoCalib siclib/utils/tools.py (02ca0d4a): compute_recall."""
    num_elements = len(errors)
    sort_idx = np.argsort(errors)
    errors = np.array(errors.copy())[sort_idx]
    recall = (np.arange(num_elements) + 1) / num_elements
    return errors, recall


def upstream_compute_auc(errors, thresholds, min_error=None):
    """GeoCalib siclib/utils/tools.py (02ca0d4a): compute_auc (its np.trapz is NumPy 2's
    np.trapezoid)."""
    errors, recall = upstream_compute_recall(errors)
    if min_error is not None:
        min_index = np.searchsorted(errors, min_error, side="right")
        min_score = min_index / len(errors)
        recall = np.r_[min_score, min_score, recall[min_index:]]
        errors = np.r_[0, min_error, errors[min_index:]]
    else:
        recall = np.r_[0, recall]
        errors = np.r_[0, errors]
    aucs = []
    for t in thresholds:
        last_index = np.searchsorted(errors, t, side="right")
        r = np.r_[recall[:last_index], recall[last_index - 1]]
        e = np.r_[errors[:last_index], t]
        auc = np.trapezoid(r, x=e) / t
        aucs.append(np.round(auc, 4))
    return aucs


def upstream_auc_metric(elements, thresholds, min_error):
    """GeoCalib siclib/utils/tools.py (02ca0d4a): AUCMetric(thresholds, elements,
    min_error).compute()."""
    if len(elements) == 0:
        return np.nan
    elements = np.array(elements)
    elements[np.isnan(elements)] = np.inf
    return upstream_compute_auc(elements, thresholds, min_error)


def upstream_evaluate_from_csv(gt_csv, pred_csv, thresholds):
    """Puffin scripts/siclib/eval/eval_understanding.py (2802af55): evaluate_from_csv; returns
    the metrics it prints instead of writing them."""
    df_gt = pd.read_csv(gt_csv, usecols=["fname", "roll", "pitch", "vfov", "width", "height"])
    df_pred = pd.read_csv(pred_csv, usecols=["fname", "roll", "pitch", "vfov"])
    df = pd.merge(df_gt, df_pred, on="fname", suffixes=("_gt", "_pred"), how="inner")
    if df.empty:
        raise ValueError("No matching 'fname' between GT and predictions.")
    mask = df["height"] > df["width"]
    ratio = (df["height"] / df["width"])[mask]
    vf_crop = df.loc[mask, "vfov_pred"]
    df.loc[mask, "vfov_pred"] = 2 * np.arctan(np.tan(vf_crop / 2) * ratio)
    for f in ("roll", "pitch", "vfov"):
        df[f"{f}_error"] = (df[f"{f}_pred"] - df[f"{f}_gt"]).abs() / np.pi * 180.0
    metrics = {}
    for f in ("roll", "pitch", "vfov"):
        errs = df[f"{f}_error"].to_numpy()
        metrics[f"mean_{f}_error"] = errs.mean()
        metrics[f"median_{f}_error"] = np.median(errs)
        aucs = upstream_auc_metric(elements=errs, thresholds=thresholds, min_error=1)
        for thr, auc in zip(thresholds, aucs):
            metrics[f"auc_{f}_error@{thr}"] = float(auc)
    return metrics


def upstream_fov2focal(fov, size):
    """GeoCalib siclib/utils/conversions.py (02ca0d4a): fov2focal."""
    return size / 2 / torch.tan(fov / 2)


def upstream_load_csv(csv_file, img_root):
    """GeoCalib siclib/datasets/simple_dataset.py (53aac495): load_csv."""
    df = pd.read_csv(csv_file)
    infos, params, gravity = [], [], []
    for _, row in df.iterrows():
        h = row["height"]
        w = row["width"]
        px = row.get("px", w / 2)
        py = row.get("py", h / 2)
        vfov = row["vfov"]
        f = upstream_fov2focal(torch.tensor(vfov), h)
        k1 = row.get("k1", 0)
        k2 = row.get("k2", 0)
        params.append(torch.tensor([w, h, f, f, px, py, k1, k2]))
        roll = row["roll"]
        pitch = row["pitch"]
        gravity.append(torch.tensor([roll, pitch]))
        infos.append({"name": row["fname"], "file_name": str(img_root / row["fname"])})
    params = torch.stack(params).float()
    gravity = torch.stack(gravity).float()
    return infos, params, gravity


class UpstreamCaptionDataset:
    """Puffin src/datasets/base_datasets.py (6a0ae61b): CaptionDataset's reads (local folders,
    no ceph), and the caption reads of CaptionDatasetGen and CaptionDatasetUnd
    (src/datasets/{generation,understanding}/caption_datasets.py) for each data_type."""

    def __init__(
        self,
        data_path,
        image_folder=None,
        cap_folder=None,
        cap_source="caption",
        min_image_size=80,
        cam_folder=None,
        cap_folder_cot=None,
    ):
        self.data_path = data_path
        self._load_data(data_path)
        self.image_folder = image_folder
        self.cap_folder = cap_folder
        self.cap_source = cap_source
        self.min_image_size = min_image_size
        self.cam_folder = cam_folder
        self.cap_folder_cot = cap_folder_cot

    def _load_data(self, data_path: str):
        if data_path.endswith(".json"):
            with open(data_path) as f:
                self.data_list = json.load(f)
        else:
            json_files = glob(f"{data_path}/*.json")
            data_list = []
            for json_file in json_files:
                with open(json_file) as f:
                    data_list += json.load(f)
            self.data_list = data_list

    def _read_image(self, image_file, image_folder=None):
        image = Image.open(os.path.join(image_folder, image_file))
        assert image.width > self.min_image_size and image.height > self.min_image_size, (
            f"Image: {image.size}"
        )
        assert image.width / image.height > 0.1, f"Image: {image.size}"
        assert image.width / image.height < 10, f"Image: {image.size}"
        return image.convert("RGB")

    def _read_json(self, annotation_file, cap_folder=None):
        with open(os.path.join(cap_folder, annotation_file)) as f:
            annotation = json.load(f)
        return annotation

    def _read_camera(self, camera_file, cam_folder):
        camera = torch.load(os.path.join(cam_folder, camera_file))
        return camera

    def _process_camera(self, camera):
        return camera / (math.pi / 2)

    def read(self, idx, loader):
        """What `loader` (one of LOADERS) reads for sample idx."""
        data_sample = self.data_list[idx]
        caption = self._read_json(data_sample["annotation"], self.cap_folder)[
            self.cap_source
        ].strip()
        data = {"caption": caption}
        if loader in ("text2image", "cam2image", "image2text", "image2text_thinking"):
            data["image"] = self._read_image(data_sample["image"], self.image_folder).convert("RGB")
        if loader == "text2image_thinking":  # CaptionDatasetGen with cap_folder_cot
            data["image"] = self._read_image(data_sample["image"], self.image_folder).convert("RGB")
            caption_cot = self._read_json(data_sample["annotation"], self.cap_folder_cot)[
                self.cap_source
            ].strip()
            caption_cot = (
                m.group(1).strip()
                if (m := re.search(r"<think>(.*?)</think>", caption_cot, re.S))
                else caption_cot
            )
            data["caption"] = caption + " " + caption_cot
        if loader == "cam2image":
            camera = self._read_camera(data_sample["camera"], self.cam_folder)
            data["cam_values"] = self._process_camera(camera)
        if loader == "text2text":  # CaptionDatasetUnd, data_type text2text
            caption_cot = self._read_json(data_sample["annotation"], self.cap_folder_cot)[
                self.cap_source
            ].strip()
            data["caption_cot"] = (
                m.group(1).strip()
                if (m := re.search(r"<think>(.*?)</think>", caption_cot, re.S))
                else caption_cot
            )
        return data


LOADERS = (
    "text2image",
    "text2image_thinking",
    "cam2image",
    "image2text",
    "image2text_thinking",
    "text2text",
)

# ---- Puffin-Gen -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    return make_out(tmp_path_factory.mktemp("interop"), 12)


@pytest.fixture(scope="module")
def gen(out, tmp_path_factory) -> Path:
    dest = tmp_path_factory.mktemp("gen") / "Puffin-Gen"
    build.build(out, dest, "gen", 20, CONFIG)
    return dest


def read_rows(path: Path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_puffins_generation_script_reads_every_gen_prompt_with_its_camera_map(gen):
    dataset = UpstreamGenerationTestDataset(
        prompt_path=str(gen / "caption" / "caption_src"), camera_path=str(gen / "camera")
    )
    rows = {Path(r["fname"]).stem: r for r in read_rows(gen / "cameras.csv")}
    assert len(dataset) == len(dataset.camera_path) == len(rows) == 20
    for index in range(len(dataset)):
        sample = dataset[index]
        row = rows[sample["sample_id"]]
        angles = [float(row[k]) for k in ("roll", "pitch", "vfov")]
        assert sample["caption"].strip() == formats.camera_sentence(*angles)
        camera = sample["camera"]  # what the model is given: the map divided by pi/2
        assert camera.dtype == torch.float32
        assert tuple(camera.shape) == (3, int(row["height"]), int(row["width"]))
        expected = perspective_field(*angles, int(row["width"]), int(row["height"])) / (math.pi / 2)
        np.testing.assert_allclose(camera.numpy(), expected, atol=1e-6)
        assert float(camera.abs().max()) <= 1.0 + 1e-6  # the scale the model was trained on


def test_puffins_generation_scorer_finds_every_generated_image_named_in_cameras_csv(gen, tmp_path):
    output = tmp_path / "Puffin-Gen_eval"
    output.mkdir()
    dataset = UpstreamGenerationTestDataset(
        prompt_path=str(gen / "caption" / "caption_src"), camera_path=str(gen / "camera")
    )
    for index in range(len(dataset)):  # stand-in for the model: the reference view, as PNG
        sample = dataset[index]
        reference = Image.open(gen / "images" / f"{sample['sample_id']}.jpg")
        reference.save(upstream_generated_image_path(output, sample))
    infos, params, gravity = upstream_load_csv(gen / "cameras.csv", output)
    assert len(infos) == 20
    assert all(cv2.imread(info["file_name"]) is not None for info in infos)
    rows = read_rows(gen / "cameras.csv")
    np.testing.assert_allclose(
        gravity.numpy(), [[float(r["roll"]), float(r["pitch"])] for r in rows], atol=1e-6
    )
    np.testing.assert_allclose(params[:, 0].numpy(), [float(r["width"]) for r in rows])


def test_geocalibs_benchmark_scripts_read_images_csv_with_the_images_folder(gen, out, tmp_path):
    und = tmp_path / "Puffin-Und"
    build.build(out, und, "und", 30, CONFIG)
    for dest, count in ((und, 30), (gen, 20)):
        infos, params, _ = upstream_load_csv(dest / "images.csv", dest / "images")
        assert len(infos) == count
        assert all(cv2.imread(info["file_name"]) is not None for info in infos)
        rows = read_rows(dest / "images.csv")
        focal = [float(r["height"]) / 2 / math.tan(float(r["vfov"]) / 2) for r in rows]
        np.testing.assert_allclose(params[:, 2].numpy(), focal, rtol=1e-6)


# ---- Puffin-Und scoring ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def und_run(out, tmp_path_factory):
    """Puffin-Und of 50 images and the output of a model on it as Puffin's understanding script
    writes it: 5 answers with no camera, 3 images without a record, one image answered twice,
    one record without an id and one naming no image of the benchmark."""
    folder = tmp_path_factory.mktemp("und")
    und = folder / "Puffin-Und"
    build.build(out, und, "und", 50, CONFIG)
    dataset = UpstreamUnderstandingTestDataset(image_dir=str(und / "images"))
    rows = {r["fname"]: r for r in read_rows(und / "cameras.csv")}
    rng = np.random.default_rng(3)
    records = []
    for index in range(len(dataset)):
        item = dataset[index]
        if index in (4, 17, 33):
            continue  # no record
        row = rows[item["id"]]
        guess = [float(row[k]) + rng.normal(0, 0.05) for k in ("roll", "pitch", "vfov")]
        if index in (1, 9, 21, 30, 44):
            text = "A hall with a staircase. I cannot tell the camera."
        elif index % 2:
            text = f"A hall. {formats.camera_sentence(*guess)}"
        else:
            text = formats.thinking_answer("The horizon tilts.", *guess)
        records.append({"id": item["id"], "output_text": text})
    records.append(
        dict(
            records[10],
            output_text="The camera parameters (roll, pitch, and "
            "field-of-view) are: 0.5000, -0.2000, 1.2000.",
        )
    )
    records.append({"id": "", "output_text": "no id"})
    records.append({"id": "9999.jpg", "output_text": "0.1, 0.2, 0.3"})
    predictions = folder / "Puffin-Und_test.json"
    predictions.write_text(json.dumps(records))
    return und, predictions


def upstream_scores(und: Path, predictions: Path, tmp_path: Path) -> dict:
    """Puffin's scorer with its defaults (--suffix jpg, --thresholds 1 5 10)."""
    pred_csv = tmp_path / f"{predictions.stem}_predictions.csv"
    upstream_write_predictions_csv(predictions, pred_csv, "jpg", 512, 512)
    return upstream_evaluate_from_csv(und / "cameras.csv", pred_csv, [1, 5, 10])


def ours_as_upstream_names(report: dict) -> dict:
    found = {}
    for name, row in report["parameters"].items():
        found[f"mean_{name}_error"] = row["mean_deg"]
        found[f"median_{name}_error"] = row["median_deg"]
        for threshold in (1, 5, 10):
            found[f"auc_{name}_error@{threshold}"] = row["auc"][str(threshold)]
    return found


def test_compat_puffin_gives_puffins_scorer_numbers(und_run, tmp_path):
    und, predictions = und_run
    expected = upstream_scores(und, predictions, tmp_path)
    report = puffin_compat.score(und / "cameras.csv", predictions, "Puffin-Und")
    found = ours_as_upstream_names(report)
    assert found.keys() == expected.keys()
    for key, value in expected.items():
        assert found[key] == pytest.approx(value, abs=1e-12), key
        assert f"{found[key]:.4f}" == f"{value:.4f}", key  # what the scorer prints
    assert report["images"] == 50 and report["scored"] == 48  # 47 images, one twice
    assert report["defaulted"] == 5 and len(report["left_out"]) == 3
    assert report["unmatched_predictions"] == ["9999.jpg"]


def test_strict_and_puffin_modes_differ_where_puffins_scorer_forgives(und_run, tmp_path):
    und, predictions = und_run
    strict = cli(
        "eval",
        "und",
        "--gt",
        und / "cameras.csv",
        "--pred",
        predictions,
        "--json",
    )
    compat = cli(
        "eval",
        "und",
        "--gt",
        und / "cameras.csv",
        "--pred",
        predictions,
        "--compat",
        "puffin",
    )
    assert strict.returncode == 0 and compat.returncode == 0, strict.stderr + compat.stderr
    strict_report = json.loads(strict.stdout)
    assert strict_report["mode"].startswith("strict")
    assert strict_report["failed"] == 3 + 5 + 1  # no record, no camera, answered twice
    assert "Mode: puffin: Puffin's released scorer" in compat.stdout
    expected = upstream_scores(und, predictions, tmp_path)
    assert (
        f"| roll | {expected['mean_roll_error']:.4f} | {expected['median_roll_error']:.4f} "
        f"| {expected['auc_roll_error@1']:.4f} |"
    ) in compat.stdout
    assert strict_report["parameters"]["roll"]["auc"]["1"] != expected["auc_roll_error@1"]


def test_compat_puffin_without_any_matching_name_stops_in_one_line(und_run, tmp_path):
    und, _ = und_run
    other = tmp_path / "other.json"
    other.write_text(json.dumps([{"id": "elsewhere.jpg", "output_text": "0.1, 0.2, 0.3"}]))
    result = cli(
        "eval",
        "und",
        "--gt",
        und / "cameras.csv",
        "--pred",
        other,
        "--compat",
        "puffin",
    )
    assert result.returncode != 0 and len(result.stderr.strip().splitlines()) == 1
    assert result.stderr.startswith("Error: ") and "no prediction names an image" in result.stderr


# ---- the training export --------------------------------------------------------------------


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Rendered 96 x 96 views (Puffin's loaders want more than 80 pixels a side), every view
    captioned with a caption, a distilled caption and reasoning, exported."""
    folder = tmp_path_factory.mktemp("export")
    config = CONFIG.__class__(
        seed=5, render=CONFIG.render.__class__(width=96, height=96), split=CONFIG.split
    )
    out = make_out(folder, 4, config)
    run_stage("render", out, config)
    layout = Layout(out)
    labels = layout.render_rows("labels")
    rows = [
        {"view_id": label["view_id"], "pass": name, "status": "ok", "text": text}
        for label in labels
        for name, text in (
            ("caption", "A long caption of a room."),
            ("distill", "A quiet room."),
            ("reasoning", "The horizon is level."),
        )
    ]
    tables.write_table(layout.captions_table, rows, tables.CAPTIONS)
    dest = folder / "training_data"
    summary = export_puffin(shards.dataset(pipeline.context(out, config)), dest)
    return dest, summary, {label["view_id"]: label for label in labels}


LOADER_FOLDERS = {  # keyword arguments of each loader, as configs/datasets/basic/*.py set them
    "text2image": dict(cap_folder="cap_folder"),
    "text2image_thinking": dict(cap_folder="cap_folder", cap_folder_cot="cap_folder_cot"),
    "cam2image": dict(cap_folder="cap_folder", cam_folder="cam_folder"),
    "image2text": dict(cap_folder="cap_folder"),
    "image2text_thinking": dict(cap_folder="cap_folder_cot"),
    "text2text": dict(cap_folder="cap_folder", cap_folder_cot="cap_folder_cot"),
}


@pytest.mark.parametrize("loader", LOADERS)
def test_the_export_loads_in_puffins_training_loaders(exported, loader):
    dest, summary, labels = exported
    folders = {key: str(dest / name) for key, name in LOADER_FOLDERS[loader].items()}
    dataset = UpstreamCaptionDataset(
        data_path=str(dest / "summary.json"), image_folder=str(dest / "local_folder"), **folders
    )
    assert len(dataset.data_list) == summary["views"] > 0
    for index, record in enumerate(dataset.data_list):
        data = dataset.read(index, loader)  # the loaders retry another sample on any error
        label = labels[Path(record["image"]).stem]
        sentence = formats.camera_sentence(label["roll"], label["pitch"], label["vfov"])
        if loader == "image2text_thinking":
            assert data["caption"] == formats.thinking_answer(
                "The horizon is level.", label["roll"], label["pitch"], label["vfov"]
            )
        elif loader == "text2image_thinking":
            assert data["caption"] == f"A quiet room. {sentence} The horizon is level."
        else:
            assert data["caption"] == f"A quiet room. {sentence}"
        if "image" in data:
            assert data["image"].size == (96, 96)
        if loader == "cam2image":
            expected = perspective_field(label["roll"], label["pitch"], label["vfov"], 96, 96)
            np.testing.assert_allclose(
                data["cam_values"].numpy(), expected / (math.pi / 2), atol=1e-6
            )
        if loader == "text2text":
            assert data["caption_cot"] == "The horizon is level."


def test_compat_puffin_names_missing_columns(und_run, tmp_path):
    _, predictions = und_run
    broken = tmp_path / "cameras.csv"
    broken.write_text("fname,roll,pitch\n0000.jpg,0.1,0.2\n")
    with pytest.raises(ValueError, match=r"missing columns \['height', 'vfov', 'width'\]"):
        puffin_compat.score(broken, predictions, "Puffin-Und")
