"""Record learner checkpoints and what the learners do after loading them.

``python tests/reference/record_checkpoints.py OUT.pt`` writes, for each learner of
``record.py``: its checkpoint after three updates (the bytes ``torch.save`` wrote), the
metrics of three more updates after ``torch.manual_seed(7)``, and the learner state after
them. ``learners_ec05839.pt`` beside this file was written on commit 3131a4f (the learners
of ec05839, ``torch.optim.Adam`` state dicts); tests/test_reference.py loads those
checkpoints into the current learners and continues them.
"""

from __future__ import annotations

import importlib.util
import io
import sys
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent


def main(out: str) -> None:
    spec = importlib.util.spec_from_file_location("reference_record", HERE / "record.py")
    rec = importlib.util.module_from_spec(spec)
    sys.modules["reference_record"] = rec
    spec.loader.exec_module(rec)
    torch.set_num_threads(1)
    result = {}
    for algo in ("ddpg", "sac", "egac"):
        learner = rec.make(algo)
        steps = rec.CASES[algo][3]
        torch.manual_seed(123)
        for i, s in enumerate(steps[:3]):
            learner.update(rec.batch(i), s)
        f = io.BytesIO()
        torch.save(learner.state_dict(), f)
        torch.manual_seed(7)
        continued = [{k: v.clone() for k, v in learner.update(rec.batch(10 + i), s).items()}
                     for i, s in enumerate(steps[3:])]
        result[algo] = {"checkpoint": torch.frombuffer(bytearray(f.getvalue()),
                                                       dtype=torch.uint8),
                        "continued": continued, "final": rec.learner_state(learner)}
    torch.save(result, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1])
