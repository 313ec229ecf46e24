"""The functional core: meta-gradients, SGD, the fused kernels and the precision scope."""
