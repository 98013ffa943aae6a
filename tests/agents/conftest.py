"""One torch thread for the agent tests: on a shared 2-core machine a second thread waiting on a busy
core makes every update several times slower (see docs/agents.md, speed section)."""

import torch

torch.set_num_threads(1)
