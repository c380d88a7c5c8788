"""Stage `aesthetic`: every view of every photography group scored on the four criteria, one
vote per group, and the photographic-guidance label (the rules: puffin4m.stages.aesthetic).

Layout of OUT/aesthetic/:
  cache.jsonl     the model's settled answers, keyed by the hash of each request (vlm.cache): a
                  rerun or a resumed run sends no request whose answer is there
  scores.parquet  one row per view and criterion (tables.AESTHETIC_SCORES)
  labels.parquet  one row per group (tables.AESTHETIC): status, best view, offsets, votes, the
                  guidance prompt and answer

Scores come from a vision-language model, online or through batch files (export, then import),
by the caption stage's request machinery and client settings ([caption] concurrency, retries);
or, without a model, from the offline scorer, whose name is in every score and label it makes.
Each run rewrites both tables whole (atomically), from the cache or from the pixels.

Aesthetic scores of photography groups: the answers parsed, the vote, the guidance label,
and an offline scorer for runs without a model.

Every view of a group (the initial view, member 0, and its neighbours) is scored from 1 to 10 on
each of the four criteria of Puffin-4M, each asked with its own template
(`prompts/aesthetic_<criterion>.j2`).

Voting rule (`vote`), over one group's score table:

1. A group with any score still pending (a batch not imported yet) is pending: no label yet.
2. A criterion votes only when every view of the group has its score. A failed answer says
   nothing about its view, and voting among the others could elect a view only because the
   better one's answer failed; so a criterion with a missing score abstains, with the reason.
3. A group where fewer than `min_criteria` criteria vote (default 3 of 4) fails, with the reason.
4. Each voting criterion gives one vote to the view it scores highest. Ties go to the most
   preferred view: the initial view first (no camera change), then the neighbours by increasing
   camera change hypot(pitch_offset, yaw_offset), then by member index.
5. The view with the most votes is the best; ties go to the highest sum of its scores over the
   voting criteria, then to the most preferred view (as in 4).

The label is the turn from the initial view to the best one: pitch_offset = best pitch - initial
pitch, yaw_offset = the signed yaw turn in [-pi, pi] (radians; both 0, and `initial_is_best`,
when the initial view wins), with the photographic-guidance prompt and answer
(`training_texts.photography_texts`).

Offline scorer (`OFFLINE_SCORER`, named in every score and label it makes): image statistics,
not a judgement of beauty. Each criterion is one deterministic statistic of the crop (a grey
copy area-resized to 128 x 128, its Sobel edge energy) or of its camera, mapped linearly from
the range [low, high] in `OFFLINE_RANGES` to the integers 1..10 (clipped). The ranges span
about the 5th to 95th percentiles of crops of real panoramas, so the scores use the whole scale:

- viewpoint creativity: tonal richness, the Shannon entropy of the 64-bin grey histogram over its
  maximum (6 bits); a view filled by a blank wall or sky scores low;
- subject emphasis: how much edge energy lies under a centred Gaussian (sigma 0.2 of the frame),
  relative to an even spread (1 = even, > 1 = detail gathers in the centre);
- compositional balance: 1 - the mean of the left-right and top-bottom imbalance of edge energy
  (|A - B| / (A + B)); visual weight evenly spread scores high;
- spatial harmonisation: levelness of the camera, 1 - (|roll| + |pitch|) / 45 degrees: verticals
  stay parallel and the horizon level when the camera is level.
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from puffin4m.engine import tables
from puffin4m.engine.errors import BadArguments
from puffin4m.engine.executor import Executor
from puffin4m.engine.stage import Context, Stage, table_status
from puffin4m.geometry.terms import load_vocabulary
from puffin4m.text import formats
from puffin4m.text.passes import (
    CRITERIA,
    HIGHEST,
    LOWEST,
    OFFLINE_SCORER,
    PASSES,
    ViewRequests,
)
from puffin4m.text.tasks import photography_texts
from puffin4m.vlm import answers
from puffin4m.vlm.requests import Result, Skipped

DEFAULT_MIN_CRITERIA = 3
BEST_VIEW_COLUMNS = (
    "best_member",
    "best_view_id",
    "best_file",
    "initial_is_best",
    "pitch_offset",
    "yaw_offset",
    "answer",
    "prompt",
    "template",
    "template_hash",
)  # null unless ok


def preference_order(members: Iterable[Mapping]) -> tuple[int, ...]:
    """Member indices from the most to the least preferred when scores tie: the initial view,
    then the neighbours by increasing camera change, then by index."""
    return tuple(
        row["member"]
        for row in sorted(
            members,
            key=lambda row: (
                row["member"] != 0,
                math.hypot(row["pitch_offset"], row["yaw_offset"]),
                row["member"],
            ),
        )
    )


@dataclass(frozen=True)
class Vote:
    """A group's vote: `best_member` when `status` is ok, else the reason (failed or pending).
    `votes` and `score_sums` are by member; `abstentions` say why a criterion did not vote."""

    status: str
    reason: str | None
    best_member: int | None
    votes: dict[int, int]
    score_sums: dict[int, int]
    voters: tuple[str, ...]
    abstentions: tuple[str, ...]


def vote(
    scores: Iterable[Mapping], preference: Sequence[int], min_criteria: int = DEFAULT_MIN_CRITERIA
) -> Vote:
    """The best view of one group by the voting rule of the module docstring. `scores`: rows
    with criterion, member, status (ok, failed or pending) and score; a (criterion, member)
    without a row is a missing score. `preference`: every member, most preferred first."""
    table = {(row["criterion"], row["member"]): row for row in scores}
    pending = sum(row["status"] == "pending" for row in table.values())
    if pending:
        return Vote("pending", f"{pending} scores not answered yet", None, {}, {}, (), ())
    voters, abstentions = [], []
    for criterion in CRITERIA:
        missing = [
            m for m in sorted(preference) if table.get((criterion, m), {}).get("status") != "ok"
        ]
        if missing:
            abstentions.append(f"{criterion}: no score for members {missing}")
        else:
            voters.append(criterion)
    votes = dict.fromkeys(preference, 0)
    sums = {m: sum(table[c, m]["score"] for c in voters) for m in preference}
    for criterion in voters:
        top = max(table[criterion, m]["score"] for m in preference)
        votes[next(m for m in preference if table[criterion, m]["score"] == top)] += 1
    if len(voters) < min_criteria:
        return Vote(
            "failed",
            f"only {len(voters)} of {len(CRITERIA)} criteria scored every view "
            f"(at least {min_criteria} must): " + "; ".join(abstentions),
            None,
            votes,
            sums,
            tuple(voters),
            tuple(abstentions),
        )
    rank = {m: position for position, m in enumerate(preference)}
    best = min(preference, key=lambda m: (-votes[m], -sums[m], rank[m]))
    return Vote("ok", None, best, votes, sums, tuple(voters), tuple(abstentions))


def group_label(
    members: Sequence[Mapping],
    scores: Iterable[Mapping],
    scorer: str,
    min_criteria: int = DEFAULT_MIN_CRITERIA,
    prompts: str | Path | None = None,
) -> dict:
    """The label of one group (a row of tables.AESTHETIC) from its photography rows (member 0
    is the initial view) and its score rows."""
    by_member = {row["member"]: row for row in members}
    initial = by_member[0]
    result = vote(scores, preference_order(members), min_criteria)
    order = sorted(by_member)
    label = {
        "group_id": initial["group_id"],
        "pano_id": initial["pano_id"],
        "status": result.status,
        "reason": result.reason,
        "scorer": scorer,
        "file": initial["file"],
        **{k: initial[k] for k in ("roll", "pitch", "yaw", "vfov", "width", "height")},
        "votes": [result.votes[m] for m in order] if result.votes else None,
        "score_sums": [result.score_sums[m] for m in order] if result.votes else None,
        "voting_criteria": list(result.voters),
        "abstentions": list(result.abstentions),
        **dict.fromkeys(BEST_VIEW_COLUMNS),
    }
    if result.status != "ok":
        return label
    best = by_member[result.best_member]
    guidance = photography_texts(initial, best, prompts)["photographic_guidance"]
    label.update(
        best_member=result.best_member,
        best_view_id=best["view_id"],
        best_file=best["file"],
        initial_is_best=result.best_member == 0,
        pitch_offset=best["pitch"] - initial["pitch"],
        yaw_offset=formats.yaw_offset(initial["yaw"], best["yaw"]),
        answer=guidance.answer,
        prompt=guidance.prompt,
        template=guidance.template,
        template_hash=guidance.template_hash,
    )
    return label


def group_labels(
    views: Iterable[Mapping],
    scores: Iterable[Mapping],
    scorer: str,
    min_criteria: int = DEFAULT_MIN_CRITERIA,
    prompts: str | Path | None = None,
) -> list[dict]:
    """The label of every group of the photography rows `views`, in group order, from the
    score rows of all groups."""
    members, by_group = _by_group(views), _by_group(scores)
    return [
        group_label(members[group], by_group.get(group, []), scorer, min_criteria, prompts)
        for group in sorted(members)
    ]


def _by_group(rows: Iterable[Mapping]) -> dict[str, list[Mapping]]:
    grouped: dict[str, list[Mapping]] = {}
    for row in rows:
        grouped.setdefault(row["group_id"], []).append(row)
    return grouped


# ---- the offline scorer --------------------------------------------------------------------

ANALYSIS_SIZE = 128
GREY_BINS = 64
CENTRE_SIGMA = 0.2  # of the frame size
OFFLINE_RANGES = {  # statistic at score 1 and at score 10 (about the 5th and 95th percentiles)
    "viewpoint_creativity": (0.4, 0.9),
    "subject_emphasis": (0.6, 1.5),
    "compositional_balance": (0.4, 1.0),
    "spatial_harmonisation": (0.0, 1.0),
}


def _tonal_entropy(grey: np.ndarray) -> float:
    counts, _ = np.histogram(grey, bins=GREY_BINS, range=(0.0, 1.0))
    p = counts[counts > 0] / counts.sum()
    return float(-(p * np.log2(p)).sum() / math.log2(GREY_BINS))


def _centre_emphasis(energy: np.ndarray) -> float:
    rows, cols = ((np.arange(n) + 0.5) / n - 0.5 for n in energy.shape)
    weight = np.exp(-(rows[:, None] ** 2 + cols[None, :] ** 2) / (2 * CENTRE_SIGMA**2))
    total = energy.sum()
    return float((energy * weight).sum() / total / weight.mean()) if total > 0 else 0.0


def _mirror_balance(energy: np.ndarray) -> float:
    total = energy.sum()
    if total <= 0:
        return 0.0
    half = ANALYSIS_SIZE // 2
    left_right = abs(energy[:, :half].sum() - energy[:, half:].sum())
    top_bottom = abs(energy[:half].sum() - energy[half:].sum())
    return float(1.0 - (left_right + top_bottom) / (2.0 * total))


def _levelness(camera: Mapping) -> float:
    return 1.0 - (abs(camera["roll"]) + abs(camera["pitch"])) / (math.pi / 4)


def offline_statistics(rgb: np.ndarray, camera: Mapping) -> dict[str, float]:
    """The statistic of each criterion for one crop (RGB, uint8) and its camera (roll, pitch)."""
    grey = cv2.cvtColor(np.ascontiguousarray(rgb[..., :3]), cv2.COLOR_RGB2GRAY)
    grey = (
        cv2.resize(grey, (ANALYSIS_SIZE, ANALYSIS_SIZE), interpolation=cv2.INTER_AREA).astype(
            np.float32
        )
        / 255.0
    )
    energy = np.hypot(
        cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
    )
    return {
        "viewpoint_creativity": _tonal_entropy(grey),
        "subject_emphasis": _centre_emphasis(energy),
        "compositional_balance": _mirror_balance(energy),
        "spatial_harmonisation": _levelness(camera),
    }


def offline_score(criterion: str, statistic: float) -> int:
    """A statistic mapped linearly from its OFFLINE_RANGES onto 1..10, clipped, rounded half up."""
    low, high = OFFLINE_RANGES[criterion]
    share = min(max((statistic - low) / (high - low), 0.0), 1.0)
    return LOWEST + int(share * (HIGHEST - LOWEST) + 0.5)


OFFLINE_BATCH = 512  # views per offline work item (a few seconds of work)


def scoring_model(models: Mapping[str, str]) -> str | None:
    """The model that scores: the one named for this stage, else the vision-language model of
    the caption pass."""
    return models.get("aesthetic") or models.get("caption")


def _score_row(view: Mapping, criterion: str, scorer: str, **facts) -> dict:
    row = dict.fromkeys(tables.AESTHETIC_SCORES.names)
    row.update(
        view_id=view["view_id"],
        group_id=view["group_id"],
        member=view["member"],
        criterion=criterion,
        scorer=scorer,
        attempts=0,
        **facts,
    )
    return row


def offline_view_scores(view: Mapping, render_folder: Path) -> list[dict]:
    """The score rows of one view by the offline scorer (failed when its crop is unreadable)."""
    image = cv2.imread(str(render_folder / view["file"]), cv2.IMREAD_COLOR)
    if image is None:
        return [
            _score_row(
                view,
                c,
                OFFLINE_SCORER,
                status="failed",
                via="offline",
                reason=f"cannot read the crop {view['file']}",
            )
            for c in CRITERIA
        ]
    statistics = offline_statistics(cv2.cvtColor(image, cv2.COLOR_BGR2RGB), view)
    return [
        _score_row(
            view,
            c,
            OFFLINE_SCORER,
            status="ok",
            via="offline",
            score=offline_score(c, statistics[c]),
            statistic=statistics[c],
        )
        for c in CRITERIA
    ]


def _offline_batch(views: Sequence[Mapping], render_folder: Path) -> list[dict]:
    return [row for view in views for row in offline_view_scores(view, render_folder)]


def offline_scores(views: list[dict], render_folder: Path, executor: Executor) -> list[dict]:
    """Every view's score rows by the offline scorer, batches of views spread over the executor
    (a batch whose worker died has failed rows saying so; the next run scores it again)."""
    batches = [views[i : i + OFFLINE_BATCH] for i in range(0, len(views), OFFLINE_BATCH)]
    work = functools.partial(_offline_batch, render_folder=render_folder)
    failed = lambda batch, reason: [
        _score_row(view, c, OFFLINE_SCORER, status="failed", via="offline", reason=reason)
        for view in batch
        for c in CRITERIA
    ]
    results = executor.map(work, batches, desc="aesthetic", unit="batch", on_failure=failed)
    return [row for rows in results for row in rows]


def _model_row(view: Mapping, criterion: str, model: str, item: Result | Skipped) -> dict:
    """The score row of one view and criterion from where its request ended."""
    row = _score_row(
        view,
        criterion,
        model,
        status=item.status,
        reason=item.reason,
        template=PASSES[criterion].template,
    )
    if isinstance(item, Result):
        row.update(request_key=item.key, template_hash=item.template_hash, attempts=item.attempts)
        if item.record is not None:
            record = item.record
            row.update(
                reason=record["reason"],
                raw_answer=record["raw"],
                served_model=record["served_model"],
                via=record["via"],
                score=int(record["text"]) if record["status"] == "ok" else None,
            )
    return row


def model_scores(ctx: Context, views: list[dict], model: str) -> tuple[list[dict], dict]:
    """Every view's score rows asked of `model` through the context's one source of answers
    (an endpoint, a batch file to export requests to, or one to import results from), and
    statistics."""
    assert ctx.answers is not None
    requests = ViewRequests(
        ctx.layout.render_dir,
        ctx.config.aesthetic,
        dict.fromkeys(CRITERIA, model),
        load_vocabulary(ctx.config.render.vocabulary),
        ctx.answers.prompts,
    )
    results, stats = answers.answer(
        ctx.answers,
        requests,
        views,
        CRITERIA,
        ctx.layout.aesthetic_cache,
        ctx.config.caption,
        ctx.retry_failed,
        "aesthetic",
    )
    rows = [
        _model_row(view, criterion, model, item)
        for criterion in CRITERIA
        for view, item in zip(views, results[criterion])
    ]
    return rows, stats


def _summary(scores: list[dict], labels: list[dict]) -> dict:
    failed = Counter(row["reason"] for row in scores if row["status"] == "failed")
    return {
        "groups": dict(Counter(label["status"] for label in labels)),
        "initial_is_best": sum(bool(label.get("initial_is_best")) for label in labels),
        "scores": dict(Counter(row["status"] for row in scores)),
        "failure_reasons": dict(failed.most_common(5)),
    }


NO_MODEL = (
    "no model to score the photography groups, so no photography shards; the offline "
    f"heuristic ({OFFLINE_SCORER}) measures image statistics, not aesthetics: set "
    "[aesthetic] offline = true (or `puffin4m aesthetic --offline`) to use it"
)


def aesthetic(ctx: Context) -> dict:
    """Score every photography view and label every group. Scores come from the model of the
    context's answer source (an endpoint, a batch file to export or one to import); without
    one, from the offline scorer, but only when the config asks for it ([aesthetic] offline):
    otherwise nothing is labelled and the summary says why. Returns the scorer and counts of
    groups and scores by status."""
    source = ctx.answers if ctx.answers is not None and ctx.answers.given else None
    if (
        source is not None
        and sum(s is not None for s in (source.endpoint, source.export_batch, source.import_batch))
        > 1
    ):
        raise BadArguments(
            "give at most one of an endpoint, a batch file to export, or one to "
            "import (none: the offline scorer)"
        )
    model = scoring_model(source.models) if source is not None else None
    if source is not None and not model:
        raise BadArguments("name the model that scores the views (--model)")
    if source is None and not ctx.config.aesthetic.offline:
        return {"skipped": NO_MODEL}
    views = ctx.layout.render_rows("photography")
    if source is not None and model:
        scorer = model
        scores, stats = model_scores(ctx, views, model)
    else:
        scorer, stats = OFFLINE_SCORER, {}
        scores = offline_scores(views, ctx.layout.render_dir, ctx.executor)
    scores.sort(key=lambda row: (row["view_id"], row["criterion"]))
    prompts = source.prompts if source is not None else None
    labels = group_labels(views, scores, scorer, ctx.config.aesthetic.min_criteria, prompts)
    tables.write_table(ctx.layout.aesthetic_scores, scores, tables.AESTHETIC_SCORES)
    tables.write_table(ctx.layout.aesthetic_labels, labels, tables.AESTHETIC)
    return {"scorer": scorer, **stats, **_summary(scores, labels)}


class Aesthetic(Stage):
    """Scores by the model of the answer source, else by the offline scorer when asked."""

    name = "aesthetic"
    reads = ("render",)

    def run(self, ctx: Context) -> dict:
        return aesthetic(ctx)

    def status(self, ctx: Context) -> dict:
        return table_status(ctx.layout.aesthetic_labels)


STAGE = Aesthetic()
