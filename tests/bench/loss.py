"""Transfers over a lossy GCS link: QGroundControl's mission uploads (each read back), parameter
download and PARAM_SETs, with its own timeouts and retries, through a relay that drops 10 / 30 / 50 %
of the datagrams both ways (tests/lossy_link.py). The lossless link in the same run is the baseline
for the times. Targets: every upload succeeds at 30 %, at least 9 of 10 at 50 %.
"""
import sys
import tempfile

from tests import lossy_link

NAME = "loss"
LOSSES = (0.0, 0.1, 0.3, 0.5)
ITEMS = 30
TARGET_OK = {0.0: 1.0, 0.1: 1.0, 0.3: 1.0, 0.5: 0.9}


def _row(t, base_s):
    ratio = t.median_upload_s() / base_s if base_s else float("nan")
    params = "failed" if t.param_list_s != t.param_list_s else f"{t.param_list_s:5.1f} s"
    return (f"  {t.loss:4.0%}   uploads {t.uploads_ok:2d}/{t.uploads:<2d}  median {t.median_upload_s():5.2f} s "
            f"({ratio:5.1f}x lossless)   read back {t.downloads_ok:2d}/{t.downloads:<2d}  "
            f"PARAM_SET {t.params_ok:2d}/{t.params:<2d}  parameter list {params}")


def run(quick=False):
    uploads = 4 if quick else 10
    param_sets = 10 if quick else 50
    print(f"\n[loss] QGroundControl transfers through a lossy relay: {uploads} uploads of {ITEMS} items, "
          f"{param_sets} PARAM_SETs per loss rate (targets: 30 % all uploads, 50 % >= 90 %)")
    failures, base_s = 0, None
    for loss in LOSSES:
        tally, log = lossy_link.run(tempfile.mkdtemp(prefix="bench-loss-"), loss, uploads, ITEMS, param_sets,
                                    seed=int(loss * 100), progress=lambda text: print(text, file=sys.stderr))
        base_s = base_s or tally.median_upload_s()
        ok = tally.uploads_ok >= TARGET_OK[loss] * tally.uploads and "Traceback" not in log
        failures += not ok
        print(_row(tally, base_s) + ("" if ok else "   MISSED"))
        for failure in tally.failures[:5]:
            print(f"         {failure}")
    return failures


if __name__ == "__main__":
    sys.exit(run(quick="--quick" in sys.argv))
