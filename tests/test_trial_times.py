"""Trial times as labs keep them: trials.csv start/end as ISO 8601 with an
offset, or naive in --timezone / a timezone column, daylight saving by the
zone's rules; wall-clock times the DST switch skips or doubles are refused
naming the row; a trial that misses its recording says by how much and, for a
whole-hour miss, suggests a local time read as UTC."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import numpy as np
import pandas as pd
import pytest
from bag_fixtures import NS, TEST_RATE, write_folder, write_spec
from fixtures import assert_no_artifact, local_log

from awac.cli import main
from mocas_tools.errors import InputError
from mocas_tools.prepare import PrepareOptions, prepare
from mocas_tools.spec import load_spec
from mocas_tools.trial_times import describe_miss
from mocas_tools.trials import read_trials_table
from mocas_tools.windows import read_windows

CET, CEST = timezone(timedelta(hours=1)), timezone(timedelta(hours=2))


def unix_ns(moment: datetime) -> int:
    return round(moment.timestamp()) * NS


def table(tmp_path, rows, **columns):
    """A trials.csv of ``rows`` (start, end) text and optional extra columns."""
    frame = pd.DataFrame({"participant": [f"P{i:02d}" for i in range(len(rows))],
                          "trial": 1, "recording": "r.mcap", "workload": "low",
                          "start": [start for start, _ in rows], "end": [end for _, end in rows],
                          **columns})
    frame.to_csv(tmp_path / "trials.csv", index=False)
    return tmp_path


def test_times_with_an_offset_are_the_instants_they_name(tmp_path):
    folder = table(tmp_path, [("2024-05-14T10:02:26.482+02:00", "2024-05-14T08:02:46.482Z"),
                              ("2024-05-14 13:32:26+0530", "2024-05-14T08:02:46.000000001Z")])
    got = read_trials_table(folder, timezone="America/New_York")   # an offset wins
    start = datetime(2024, 5, 14, 8, 2, 26, tzinfo=timezone.utc)
    assert got["start_ns"].tolist() == [unix_ns(start) + 482_000_000, unix_ns(start)]
    assert got["end_ns"].tolist() == [unix_ns(start) + 20 * NS + 482_000_000,
                                      unix_ns(start) + 20 * NS + 1]


def test_naive_times_are_read_in_the_zone_across_daylight_saving(tmp_path):
    folder = table(tmp_path, [("2024-03-30 12:00:00", "2024-03-30 12:00:20"),     # CET
                              ("2024-04-01 12:00:00", "2024-04-01 12:00:20"),     # CEST
                              ("2024-10-27 12:00:00", "2024-10-27 12:00:20")])    # CET again
    got = read_trials_table(folder, timezone="Europe/Berlin")
    expected = [unix_ns(datetime(2024, 3, 30, 12, tzinfo=CET)),
                unix_ns(datetime(2024, 4, 1, 12, tzinfo=CEST)),
                unix_ns(datetime(2024, 10, 27, 12, tzinfo=CET))]
    assert got["start_ns"].tolist() == expected
    assert (got["end_ns"] - got["start_ns"]).tolist() == [20 * NS] * 3


@pytest.mark.parametrize("local, what, offsets", [
    ("2024-03-31 02:30:00", "does not exist there", r"\+01:00 or \+02:00"),
    ("2024-10-27 02:30:00", "is ambiguous there", r"\+01:00 or \+02:00"),
])
def test_a_wall_time_the_switch_skips_or_doubles_is_refused_naming_the_row(
        tmp_path, local, what, offsets):
    folder = table(tmp_path, [("2024-03-30 12:00:00", "2024-03-30 12:00:20"),
                              (local, "2024-10-28 12:00:00")])
    with pytest.raises(InputError, match=rf"trials\.csv: row 3: column start: {what} .*{offsets}"):
        read_trials_table(folder, timezone="Europe/Berlin")


def test_naive_times_without_a_zone_are_refused_asking_for_one(tmp_path):
    folder = table(tmp_path, [("2024-05-14 10:02:26", "2024-05-14 10:02:46")])
    with pytest.raises(InputError, match=r"row 2: column start: .* has no UTC offset.*--timezone"):
        read_trials_table(folder)
    with pytest.raises(InputError, match=r"--timezone: unknown time zone 'Mars/Olympus'"):
        read_trials_table(folder, timezone="Mars/Olympus")
    for name in ("Europe", "x" * 1000):   # a folder of the zone database; too long a path
        with pytest.raises(InputError, match=r"--timezone: unknown time zone '"):
            read_trials_table(folder, timezone=name)


def test_a_timezone_column_gives_each_row_its_zone(tmp_path):
    folder = table(tmp_path, [("2024-05-14 10:00:00", "2024-05-14 10:00:20")] * 2,
                   timezone=["Europe/Berlin", "Europe/London"])
    got = read_trials_table(folder, timezone="Asia/Tokyo")   # a cell wins over --timezone
    assert got["start_ns"].tolist() == [
        unix_ns(datetime(2024, 5, 14, 10, tzinfo=CEST)),
        unix_ns(datetime(2024, 5, 14, 10, tzinfo=timezone(timedelta(hours=1))))]
    table(tmp_path, [("2024-05-14 10:00:00", "2024-05-14 10:00:20")], timezone=["CEST"])
    with pytest.raises(InputError, match=r"row 2: column timezone: unknown time zone 'CEST'"):
        read_trials_table(tmp_path)


def test_start_ns_beside_start_must_agree(tmp_path):
    start = unix_ns(datetime(2024, 5, 14, 10, tzinfo=CEST))
    rows = [("2024-05-14T10:00:00.000+02:00", "2024-05-14T10:00:20+02:00")]
    table(tmp_path, rows, start_ns=[start + 400_000], end_ns=[start + 20 * NS])
    got = read_trials_table(tmp_path)
    assert got["start_ns"].tolist() == [start + 400_000]     # the ns as written, within 1 ms
    table(tmp_path, rows, start_ns=[start + 3600 * NS], end_ns=[start + 20 * NS])
    with pytest.raises(InputError, match=r"row 2: column start: .* is \+3600\.000 s from its "
                                         r"start_ns"):
        read_trials_table(tmp_path)


@pytest.mark.parametrize("text", ["14/05/2024 10:00", "2024-05-14", "tomorrow", "",
                                  "2024-02-30 10:00:00", "2024-13-01T10:00Z"])
def test_a_time_that_is_not_iso_8601_is_refused(tmp_path, text):
    table(tmp_path, [(text, "2024-05-14T10:00:20Z")])
    with pytest.raises(InputError, match=r"row 2: column start: "):
        read_trials_table(tmp_path, timezone="UTC")


def test_a_miss_says_how_far_off_and_names_a_whole_hour_shift():
    first, last = 1_000 * NS, 1_100 * NS
    late = describe_miss(first, last, 1_000 * NS + 3610 * NS, 1_000 * NS + 3630 * NS)
    assert late.startswith("3510.0 s after the recording ends (1970-01-01T00:18:20.000Z)")
    assert "1 h earlier it would lie inside: a local time read as UTC" in late
    early = describe_miss(first, last, first - 7200 * NS + 5 * NS, first - 7200 * NS + 25 * NS)
    assert "7175.0 s before the recording starts" in early and "2 h later" in early
    odd = describe_miss(first, last, first - 500 * NS, first - 480 * NS)
    assert "whole" not in odd and "local time" not in odd and "ns since the epoch" in odd
    assert describe_miss(first, last, first + 10 * NS, first + 30 * NS) is None
    part = describe_miss(first, last, last - 5 * NS, last + 15 * NS)
    assert part.startswith("15.0 s of its 20.0 s outside the recording")


@pytest.mark.slow
def test_prepare_reads_local_times_as_the_ns_table_and_names_an_hour_off(tmp_path):
    by_ns = write_folder(tmp_path / "ns")
    spec = load_spec(write_spec(by_ns))
    options = PrepareOptions(rate_hz=TEST_RATE)
    expected = read_windows(prepare(by_ns, spec, options, tmp_path / "root_ns"))
    by_local = write_folder(tmp_path / "local")
    local_log(by_local, "Europe/Berlin")
    got = read_windows(prepare(by_local, spec, PrepareOptions(rate_hz=TEST_RATE,
                                                              timezone="Europe/Berlin"),
                               tmp_path / "root_local"))
    assert got.meta["t_start_ns"].tolist() == expected.meta["t_start_ns"].tolist()
    for name in expected.modalities:
        np.testing.assert_array_equal(got.arrays[name], expected.arrays[name])

    root = tmp_path / "root_utc"
    code = main(["prepare", str(by_local), "--spec", str(by_ns / "spec.toml"),
                 "--rate", str(TEST_RATE), "--timezone", "UTC", "--root", str(root), "--quiet"])
    assert code == 2
    assert_no_artifact(root)
    with pytest.raises(InputError, match=r"trial P01/1 \(trials\.csv row 2\): 35\d\d\.\d s after the "
                                         r"recording ends .*1 h earlier it would lie inside: a "
                                         r"local time read as UTC"):
        prepare(by_local, spec, PrepareOptions(rate_hz=TEST_RATE, timezone="UTC"), root)
    with pytest.raises(InputError, match=r"has no UTC offset"):
        prepare(by_local, spec, options, root)


def test_the_table_at_once_reads_as_row_by_row():
    from pathlib import Path

    from mocas_tools.trial_times import _parsed_ns, _row_by_row_ns

    texts = pd.Series(["2024-03-30 12:00:00", "2024-04-01T12:00:00.123456789", "2024-10-27 01:59:59",
                       "2024-10-27 03:00", "2024-05-14T10:02:26.482+02:00", "2024-05-14 13:32:26+0530",
                       "2024-05-14T08:02:46Z", "2024-07-01 09:00:00"])
    zones = pd.Series(["Europe/Berlin"] * 4 + [None] * 3 + ["America/New_York"], dtype=object)
    at_once = _parsed_ns(texts, zones)
    assert at_once.tolist() == _row_by_row_ns(texts, zones, Path("t.csv"), "start").tolist()
    assert at_once[-1] == unix_ns(datetime(2024, 7, 1, 9, tzinfo=timezone(timedelta(hours=-4))))
