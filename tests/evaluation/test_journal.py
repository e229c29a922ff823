"""The run journal: finished batches survive a cut-off, and a resume never mixes two runs."""

import json

import pytest

from lapctl.errors import ConfigurationError
from lapctl.evaluation.cells import Cell
from lapctl.evaluation.episode import EpisodeResult
from lapctl.evaluation.journal import (
    JOURNAL_NAME,
    BatchKey,
    NothingToResumeError,
    ResumeCommitWarning,
    RunJournal,
    UnfinishedRunError,
)

PLAN = {"suite": "t", "episodes_per_cell": 4, "seed": 0}
CELL = Cell("random", "recover", "A")
KEYS = [BatchKey("random", CELL, None, (1, 2)), BatchKey("random", CELL, None, (3, 4))]
#: the same keys as journals store them (the format of every journal written so far)
TEXTS = ["random|random/recover/A/-|None|1,2", "random|random/recover/A/-|None|3,4"]


def test_a_key_is_stored_as_the_text_old_journals_hold():
    assert [k.text for k in KEYS] == TEXTS
    from lapctl.evaluation.runner import Batch

    batch = Batch(0, Cell("dqn", "track", "B", "line"), (7, 8), "m.safetensors")
    assert BatchKey.of(batch, "dqn-paper") == BatchKey(
        "dqn-paper", batch.cell, "m.safetensors", (7, 8)
    )
    assert BatchKey.of(batch).text == "|dqn/track/B/line|m.safetensors|7,8"


def test_a_journal_written_before_the_structured_keys_still_resumes(tmp_path):
    """A journal file as the string-keyed code wrote it (plan digest of the joined texts)."""
    import hashlib

    plan = {
        **PLAN,
        "batches": 2,
        "batches_sha256": hashlib.sha256("\n".join(TEXTS).encode()).hexdigest(),
    }
    lines = [
        {"journal": 1, "plan": plan},
        {"segment": {"commit": "abc", "started": "2026-01-01T00:00:00+0000"}},
        {
            "batch": 1,
            "key": TEXTS[1],
            "t": 2.5,
            "results": [result(3).to_dict(), result(4).to_dict()],
        },
    ]
    (tmp_path / JOURNAL_NAME).write_text("".join(json.dumps(x) + "\n" for x in lines))
    again = start(tmp_path, resume=True)
    assert list(again.done) == [1] and [r.seed for r in again.done[1]] == [3, 4]
    again.close()


def result(seed, success=True, trace=()):
    return EpisodeResult(
        seed, success, 5, 0.4, 0.01, 0.9, 3, 0.2, 0.001, 1e-5, 0, 0.03, 0.2, 5.1, trace
    )


def start(tmp_path, resume=False, plan=PLAN, keys=KEYS):
    return RunJournal.open(tmp_path, plan, keys, resume=resume, segment={"commit": "abc"})


def cut_after_one_batch(tmp_path, segment=None):
    """A run stopped after its batch 0 finished (its journal holds that batch)."""
    segment = {"commit": "abc"} if segment is None else segment
    j = RunJournal.open(tmp_path, PLAN, KEYS, resume=False, segment=segment)
    j.record(0, [result(1), result(2)])
    j.close()


def batch_line(index, key, results, **fields):
    return json.dumps({"batch": index, "key": key, **fields, "results": results})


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
    j.record(0, [lost, result(2)])
    j.close()
    assert start(tmp_path, resume=True).done[0] == [lost, result(2)]


def test_an_unfinished_run_is_not_overwritten_without_resume(tmp_path):
    cut_after_one_batch(tmp_path)
    with pytest.raises(
        UnfinishedRunError, match="unfinished run .*1 of its batches.*resume it"
    ) as e:
        start(tmp_path)
    assert e.value.saved == 1 and isinstance(e.value, ConfigurationError)
    assert '"batch": 0' in (tmp_path / JOURNAL_NAME).read_text()  # untouched


def test_a_resume_with_other_settings_is_refused(tmp_path):
    cut_after_one_batch(tmp_path)
    with pytest.raises(ConfigurationError, match=r"seed: 0 there, 1 now"):
        start(tmp_path, resume=True, plan={**PLAN, "seed": 1})
    with pytest.raises(ConfigurationError, match="the batches differ"):
        start(tmp_path, resume=True, keys=[KEYS[0], BatchKey("random", CELL, None, (1, 2, 5))])


def test_a_torn_last_line_is_dropped_and_the_rest_kept(tmp_path):
    cut_after_one_batch(tmp_path)
    path = tmp_path / JOURNAL_NAME
    line = batch_line(1, TEXTS[1], [result(3).to_dict()], t=1.0)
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
        (lambda lines: lines + [batch_line(7, "x", [])], "out of range"),
        (lambda lines: lines + [batch_line(1, "other", [])], "not the planned batch"),
        (lambda lines: lines + [batch_line(1, TEXTS[1], [{"x": 1}])], "not an episode record"),
        (lambda lines: lines + ['{"what": 1}'], "unknown journal record"),
        (lambda lines: lines + ['{"segment": 5}'], "segment is not a JSON object"),
        (
            lambda lines: lines + [batch_line(1, TEXTS[1], [result(3).to_dict()])],
            "other episodes than its seeds",
        ),
        (
            lambda lines: (
                lines + [batch_line(1, TEXTS[1], [result(3).to_dict(), result(4).to_dict()], t="x")]
            ),
            "bad time",
        ),
    ],
)
def test_a_damaged_journal_is_a_clear_error(tmp_path, damage, match):
    cut_after_one_batch(tmp_path)  # a saved batch: the journal is worth keeping
    path = tmp_path / JOURNAL_NAME
    lines = damage(path.read_text().splitlines())
    path.write_text("".join(line + "\n" for line in lines))
    with pytest.raises(ConfigurationError, match=match):
        start(tmp_path, resume=True)


def test_resume_without_a_journal_starts_the_run_and_prints_nothing(tmp_path, capsys):
    j = start(tmp_path, resume=True)
    assert j.done == {} and len(j.segments) == 1
    j.close()
    assert capsys.readouterr() == ("", "")  # library code prints nothing


def test_a_journal_without_a_saved_batch_is_replaced(tmp_path):
    start(tmp_path).close()  # stopped before its first batch finished
    j = start(tmp_path)  # no --resume needed: there is nothing to lose
    assert j.done == {}
    j.close()
    (tmp_path / JOURNAL_NAME).write_text('{"journal": 1, "pl')  # a torn header
    again = start(tmp_path, resume=True)
    assert again.done == {}
    again.close()


def test_resume_after_a_finished_run_is_refused(tmp_path):
    (tmp_path / "results.json").write_text("[]")
    with pytest.raises(NothingToResumeError, match="nothing to resume"):
        start(tmp_path, resume=True)


def test_two_runs_cannot_share_a_folder(tmp_path):
    j = start(tmp_path)
    with pytest.raises(ConfigurationError, match="another run is writing"):
        start(tmp_path, resume=True)
    j.finish()
    start(tmp_path).finish()  # the lock went with the first run


def test_a_resume_at_another_commit_is_warned_and_recorded(tmp_path, capsys):
    cut_after_one_batch(tmp_path)
    with pytest.warns(ResumeCommitWarning, match="resuming at commit def a run started at abc"):
        again = RunJournal.open(tmp_path, PLAN, KEYS, resume=True, segment={"commit": "def"})
    assert capsys.readouterr().err == ""
    assert [s["commit"] for s in again.segment_record()] == ["abc", "def"]
    again.close()


def test_an_earlier_start_that_saved_nothing_is_left_out_of_the_record(tmp_path):
    start(tmp_path).close()
    cut_after_one_batch(tmp_path)
    again = start(tmp_path, resume=True)
    record = again.segment_record()
    assert len(record) == 2 and record[0]["batches"] == 1
    assert again.record_meta()["wall_s"] == pytest.approx(
        sum(s["wall_s"] for s in record), abs=0.01
    )
    again.close()


def test_a_non_text_journal_is_a_clear_error(tmp_path):
    cut_after_one_batch(tmp_path)
    path = tmp_path / JOURNAL_NAME
    path.write_bytes(path.read_bytes() + b"\xff\xfe{bad\n")
    with pytest.raises(ConfigurationError, match="corrupt journal line"):
        start(tmp_path, resume=True)


def test_model_digests_name_the_weights(tmp_path):
    from lapctl.evaluation.journal import model_digests

    a, b = tmp_path / "a.safetensors", tmp_path / "b.safetensors"
    a.write_bytes(b"one")
    b.write_bytes(b"two")
    assert model_digests(None) == {}
    one = model_digests(str(a))
    assert list(one) == [str(a)] and len(one[str(a)]) == 64
    both = model_digests({"A": a, "B": b})
    assert both[str(a)] == one[str(a)] != both[str(b)]
    with pytest.raises(ConfigurationError, match="cannot read the model"):
        model_digests(str(tmp_path / "missing"))


def test_a_run_resumed_on_another_machine_names_both(tmp_path):
    intel = {"cpu_model": "Intel Xeon", "cpu_count": 2}
    amd = {"cpu_model": "AMD EPYC", "cpu_count": 2}
    seg = {"commit": "abc", "machine": intel}
    cut_after_one_batch(tmp_path, seg)
    same = RunJournal.open(tmp_path, PLAN, KEYS, resume=True, segment=seg)
    assert "machines" not in same.record_meta()  # one machine: nothing to say
    same.close()
    other = RunJournal.open(tmp_path, PLAN, KEYS, resume=True, segment={**seg, "machine": amd})
    meta = other.record_meta()
    assert meta["machines"] == [intel, amd]
    assert [s["machine"] for s in meta["segments"]] == [intel, amd]
    other.close()


def test_a_start_that_did_not_record_its_machine_is_named_unknown(tmp_path):
    amd = {"cpu_model": "AMD EPYC", "cpu_count": 2}
    cut_after_one_batch(tmp_path)  # a journal from before segments named their machine
    new = RunJournal.open(
        tmp_path, PLAN, KEYS, resume=True, segment={"commit": "abc", "machine": amd}
    )
    meta = new.record_meta()
    assert meta["machines"] == [None, amd]
    new.close()
