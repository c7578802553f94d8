"""GP residual model: SE kernel (kk), residual GP (EQgp), covariance propagation (EQcov)."""

from lapctl.gp.kernel import se_kernel, se_kernel_scaled
from lapctl.gp.propagate import lambda_max_2x2, propagate_sigma, propagate_sigma_s
from lapctl.gp.residual import (
    OFFLINE_FORMAT,
    OFFLINE_FORMAT_VERSION,
    ResidualGP,
    input_names,
    load_offline_for,
    read_offline_samples,
    save_offline_samples,
)

__all__ = [
    "OFFLINE_FORMAT",
    "OFFLINE_FORMAT_VERSION",
    "ResidualGP",
    "input_names",
    "lambda_max_2x2",
    "load_offline_for",
    "propagate_sigma",
    "propagate_sigma_s",
    "read_offline_samples",
    "save_offline_samples",
    "se_kernel",
    "se_kernel_scaled",
]
