"""The experiments' checks import their shared helpers (`policy_checks`) as scripts do: put experiments/ on the path."""

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
torch.set_num_threads(1)
