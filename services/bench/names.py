"""What the CLI's bench options name (the learner bench's modes and variants, the fuzz bench's kinds), apart
from the benches so that building the parser imports no torch: every `sesa` command builds all of it, the
health checks compose runs every few seconds included."""

from dataclasses import fields

from common.config import LearnerConfig

# mode -> (precision, memory_format, learner.compile)
MODES = {"fp32": ("fp32", "contiguous", False), "fp32_cl": ("fp32", "channels_last", False),
         "bf16": ("bf16", "channels_last", False), "bf16_contig": ("bf16", "contiguous", False),
         "fp32_compiled": ("fp32", "contiguous", True), "bf16_compiled": ("bf16", "channels_last", True)}
VARIANTS = next(f for f in fields(LearnerConfig) if f.name == "variant").metadata["choices"]

# what `sesa bench fuzz` sends bad messages as
KINDS = ("transitions", "sample_request", "priorities", "depth_request", "weights")

# `sesa bench pipeline`'s steps per measurement: each ends with a drain (the last groups' depth waited for, ~L),
# which a run has once; at 10 steps that drain was ~7% of the pipelined loop's time per step at L = 20 ms
PIPELINE_STEPS = 40
