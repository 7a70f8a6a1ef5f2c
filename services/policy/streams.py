"""The Redis names the policy's front-ends and workers share."""

from __future__ import annotations

import redis

STREAM = "funcanon:policy:requests"  # QueuedRequest entries
GROUP = "policy-workers"  # the workers' consumer group
DEAD = "funcanon:policy:dead"  # dead-letter stream: entries no worker could answer
REPLIES = "funcanon:policy:replies:"  # + a front-end's id: its WorkerReply entries
BATCH_SIZES = "funcanon:policy:batch_sizes"  # hash: batch size -> forward passes
REPLY_MAXLEN = 10_000  # approximate cap of a reply or dead-letter stream
WORKERS = "funcanon:policy:workers"  # sorted set: worker name -> when it last said it is alive (wall time)
BEAT_S = 0.5  # how often a worker says so, from a thread of its own (a long batch does not silence it)
ALIVE_S = 2.0  # a worker silent this long is taken for dead


def ensure_group(client: redis.Redis) -> None:
    """The stream and its consumer group, from the start of the stream (nothing queued before is skipped)."""
    try:
        client.xgroup_create(STREAM, GROUP, id="0", mkstream=True)
    except redis.ResponseError as e:
        if "BUSYGROUP" not in str(e):
            raise
