"""How lossy a client's link is, read from the gaps in the sequence numbers of what it sends, and how
many copies of a transfer reply get through that loss.

A mission or parameter transfer is a chain of small handshakes, and a GCS gives up on one after a
few retries (QGroundControl waits 1.5 s for the vehicle's next MISSION_REQUEST and never re-asks for
the final MISSION_ACK). Over a link that drops datagrams, the vehicle sends its handshake replies more
than once, enough that one copy almost surely arrives. It cannot see its own losses, so it takes the
loss towards the GCS to be the loss it sees coming from the GCS. On a clean link one copy goes out.
"""
import math

ALPHA = 1 / 16              # weight of each packet in the running loss fraction (about the last 32)
LOSSY_ABOVE = 0.02          # below this loss one copy goes out (a clean link shows no gaps at all)
DELIVERY_TARGET = 0.99      # the chance that at least one copy arrives
MAX_COPIES = 4              # at 50 % loss: 94 % of replies arrive, and the GCS's retries cover the rest
SEQ_JUMP = 128              # a gap this large is a restarted or reordered sender, not loss


class LinkQuality:
    __slots__ = ("last_seq", "loss")

    def __init__(self):
        self.last_seq = {}          # (sysid, compid) -> sequence number of its last packet
        self.loss = 0.0             # running fraction of the sender's packets that did not arrive

    def observe(self, source, seq):
        last = self.last_seq.get(source)
        self.last_seq[source] = seq
        if last is None:
            return
        missed = (seq - last - 1) & 0xFF
        if missed >= SEQ_JUMP:
            missed = 0
        keep = 1.0 - ALPHA
        # `missed` lost packets, then this one arrived: each moves the fraction by ALPHA.
        self.loss = (1.0 - (1.0 - self.loss) * keep ** missed) * keep

    def copies(self) -> int:
        if self.loss < LOSSY_ABOVE:
            return 1
        loss = min(self.loss, 0.95)
        return min(MAX_COPIES, math.ceil(math.log(1.0 - DELIVERY_TARGET) / math.log(loss)))
