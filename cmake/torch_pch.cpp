// Translation unit that owns the shared LibTorch precompiled header (cmake/Torch.cmake).
#include <torch/torch.h>
