"""A million frames at the speed the sockets take them: hypothesis draws a corpus (a few thousand
messages or datagrams, every value from the strategies), and a seeded mixer recombines it, each new
message taking every field from some corpus message of its type, then damages its frame as the
strategies do. Hypothesis alone draws a few hundred examples a second here: too slow for 10^6.
"""
import random

from hypothesis import HealthCheck, Phase, given, seed, settings

from . import strategies as S
from .dialect import MESSAGES


def collect(strategy, count, seed_value):
    """`count` examples of `strategy`, the same ones for the same seed (no database, no shrinking)."""
    out = []

    @settings(max_examples=count, database=None, deadline=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @seed(seed_value)
    @given(strategy)
    def draw(example):
        out.append(example)
    draw()
    return out


class MessageMixer:
    def __init__(self, corpus, sysid, seed_value, srcs=((250, 190),)):
        self.rng = random.Random(seed_value)
        self.pick = S.RandomPick(self.rng)
        self.sysid = sysid
        self.srcs = srcs
        self.names = [m.get_type() for m in corpus]         # the corpus's weights, kept
        self.pools = {}
        for msg in corpus:
            pool = self.pools.setdefault(msg.get_type(), {})
            for field, value in msg.fuzz_fields.items():
                pool.setdefault(field, []).append(value)

    def message(self):
        name = self.rng.choice(self.names)
        pool = self.pools[name]
        kw = {field: self.rng.choice(values) for field, values in pool.items()}
        return S._tame(MESSAGES[name](**kw), self.sysid)

    def frame(self):
        msg = self.message()
        data = S.pack(msg, self.rng.choice(self.srcs), mavlink1=self.rng.randrange(5) == 0)
        return S.damage(data, self.pick)


class DatagramMixer:
    def __init__(self, corpus, seed_value):
        self.rng = random.Random(seed_value)
        self.pick = S.RandomPick(self.rng)
        self.corpus = corpus

    def frame(self):
        return S.damage_datagram(self.rng.choice(self.corpus), self.pick)
