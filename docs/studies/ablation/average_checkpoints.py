"""Average the weights of several learner checkpoints of one run into a new checkpoint file (the last one's
learner state otherwise): does an average of late iterates drive better than the iterates themselves?

    .venv/bin/python docs/studies/ablation/average_checkpoints.py OUT.sesa CKPT [CKPT ...]
"""

import hashlib
import io
import sys

import torch

from services.learner.checkpoint import FORMAT_VERSION, HEADER, MAGIC, read_checkpoint


def main() -> None:
    out, paths = sys.argv[1], sys.argv[2:]
    bodies = [read_checkpoint(p) for p in paths]
    body = bodies[-1]
    body["nets"] = {k: (torch.stack([b["nets"][k].float() for b in bodies]).mean(0).to(v.dtype)
                        if v.is_floating_point() else v) for k, v in body["nets"].items()}
    buf = io.BytesIO()
    torch.save(body, buf)
    payload = buf.getvalue()
    with open(out, "wb") as f:
        f.write(HEADER.pack(MAGIC, FORMAT_VERSION, len(payload), hashlib.sha256(payload).digest()))
        f.write(payload)
    print(f"{out}: the mean of {len(paths)} checkpoints, steps {[int(b['step']) for b in bodies]}")


if __name__ == "__main__":
    main()
