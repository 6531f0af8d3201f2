import torch
from mmdet.utils import register_all_modules

import ssga_mmdet  # noqa: F401  (registers the plugin)

# As a config with default_scope='mmdet' would: mmdet's modules registered, scope set.
register_all_modules(init_default_scope=True)
torch.set_num_threads(1)  # the suite runs on small CPUs; one thread per test process
