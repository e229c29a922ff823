"""The run journal: finished batches survive a cut-off, and a resume never mixes two runs."""

import json

import pytest

from lapctl.errors import ConfigurationError
from lapctl.evaluation.episode import EpisodeResult
from lapctl.evaluation.journal import JOURNAL_NAME, RunJournal

PLAN = {"suite": "t", "episodes_per_cell": 4, "seed": 0}
KEYS = ["random|random/recover/A/-|None|1,2", "random|random/recover/A/-|None|3,4"]


def result(seed, success=True, trace=()):
    return EpisodeResult(
        seed, success, 5, 0.4, 0.01, 0.9, 3, 0.2, 0.001, 1e-5, 0, 0.03, 0.2, 5.1, trace
    )


def start(tmp_path, resume=False, plan=PLAN, keys=KEYS):
    return RunJournal.open(tmp_path, plan, keys, resume=resume, segment={"commit": "abc"})


def test_finished_batches_come_back_on_resume(tmp_path):
    j = start(tmp_path)
    assert j.done == {}
    j.record(1, [result(3, trace=((0.1, -0.2), (0.0, 0.0))), result(4, success=False)])
    j.close()
    again = start(tmp_path, resume=True)
    assert list(again.done) == [1]
    assert again.done[1] == [result(3, trace=((0.1, -0.2), (0.0, 0.0))), result(4, False)]
    assert [s["commit"] for s in again.segments] == ["abc", "abc"]
    record = again.segment_record()
    assert len(record) == 2 and all(s["wall_s"] >= 0 for s in record)
    again.record(0, [result(1), result(2)])
    again.finish()
    assert not (tmp_path / JOURNAL_NAME).exists()


def test_an_infinite_error_survives_the_journal(tmp_path):
    j = start(tmp_path)
    lost = EpisodeResult(
        1, False, 1, float("inf"), float("inf"), 0.0, 1, 0.1, 0.0, 0.0, 0, 0.0, 0.1, 5.0
    )
    j.record(0, [lost])
    j.close()
    assert start(tmp_path, resume=True).done[0] == [lost]


def test_an_unfinished_run_is_not_overwritten_without_resume(tmp_path):
    j = start(tmp_path)
    j.record(0, [result(1), result(2)])
    j.close()
    with pytest.raises(ConfigurationError, match="unfinished run .*1 of its batches.*--resume"):
        start(tmp_path)
    assert '"batch": 0' in (tmp_path / JOURNAL_NAME).read_text()  # untouched


def test_a_resume_with_other_settings_is_refused(tmp_path):
    start(tmp_path).close()
    with pytest.raises(ConfigurationError, match=r"seed: 0 there, 1 now"):
        start(tmp_path, resume=True, plan={**PLAN, "seed": 1})
    with pytest.raises(ConfigurationError, match="the batches differ"):
        start(tmp_path, resume=True, keys=[KEYS[0], KEYS[0] + ",5"])


def test_a_torn_last_line_is_dropped_and_the_rest_kept(tmp_path):
    j = start(tmp_path)
    j.record(0, [result(1), result(2)])
    j.close()
    path = tmp_path / JOURNAL_NAME
    line = json.dumps({"batch": 1, "key": KEYS[1], "t": 1.0, "results": [result(3).to_dict()]})
    path.write_text(path.read_text() + line[: len(line) // 2])  # killed mid-write
    again = start(tmp_path, resume=True)
    assert list(again.done) == [0]
    again.close()
    text = path.read_text()
    assert text.endswith("\n") and all(json.loads(x) for x in text.splitlines())


@pytest.mark.parametrize(
    "damage, match",
    [
        (lambda lines: lines[:1] + ["{not json"] + lines[1:], "corrupt journal line"),
        (lambda lines: ['{"journal": 99, "plan": {}}'] + lines[1:], "version 1"),
        (
            lambda lines: lines + [json.dumps({"batch": 7, "key": "x", "results": []})],
            "out of range",
        ),
        (
            lambda lines: lines + [json.dumps({"batch": 1, "key": "other", "results": []})],
            "not the planned batch",
        ),
        (
            lambda lines: lines + [json.dumps({"batch": 1, "key": KEYS[1], "results": [{"x": 1}]})],
            "not an episode record",
        ),
        (lambda lines: lines + ['{"what": 1}'], "unknown journal record"),
        (lambda lines: [], "empty journal"),
    ],
)
def test_a_damaged_journal_is_a_clear_error(tmp_path, damage, match):
    start(tmp_path).close()
    path = tmp_path / JOURNAL_NAME
    lines = damage(path.read_text().splitlines())
    path.write_text("".join(line + "\n" for line in lines))
    with pytest.raises(ConfigurationError, match=match):
        start(tmp_path, resume=True)


def test_resume_without_a_journal_starts_the_run(tmp_path, capsys):
    j = start(tmp_path, resume=True)
    assert j.done == {} and len(j.segments) == 1
    j.close()
    assert "starting the run" in capsys.readouterr().err
