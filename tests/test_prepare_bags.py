"""The bag helpers of bag_fixtures.py read back with independent readers."""

from __future__ import annotations

import sqlite3

from bag_fixtures import T0, mcap_to_db3, signal_topics, write_mcap
from mcap.reader import make_reader


def test_written_bag_reads_back_with_mcap_reader(tmp_path):
    topics = signal_topics(T0, 1)
    path = write_mcap(tmp_path / "b.mcap", topics)
    with open(path, "rb") as handle:
        counts = {}
        for _, channel, _ in make_reader(handle).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts == {topic: len(entry[1]) for topic, entry in topics.items()}


def test_db3_twin_has_every_message(tmp_path):
    topics = signal_topics(T0, 1)
    db3 = mcap_to_db3(write_mcap(tmp_path / "b.mcap", topics), tmp_path / "b.db3")
    connection = sqlite3.connect(db3)
    count = connection.execute("SELECT COUNT(*) FROM messages").fetchone()[0]
    connection.close()
    assert count == sum(len(entry[1]) for entry in topics.values())
