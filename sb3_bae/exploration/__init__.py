from sb3_bae.exploration.information_gain import (
    gaussian_information_gain,
    gaussian_kl_divergence,
    jensen_renyi_divergence,
)

__all__ = ["gaussian_information_gain", "gaussian_kl_divergence", "jensen_renyi_divergence"]
