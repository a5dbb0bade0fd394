"""
Per-plant controller configurations for the offline experiments (parameter names of the schema).

``seesaw_lagrange`` uses the shipped defaults of ``dsmfnnc_ros.params`` unchanged (the ROS
controller's configuration).  The paper plants get their pairing, signs and gains here; where the
paper's numbers were changed, the comment says why.  ``preset(plant, law)`` merges: schema
defaults < plant preset < force limit of the plant.
"""
from __future__ import annotations

from typing import Any

from ..params import defaults

PRESETS: dict[str, dict[str, Any]] = {
    'seesaw_lagrange': {},
    # eq. 48 as printed; paper structure (theta main, x sub) and the paper's c1, phi_z, Z_upper.
    # c2 = 4 instead of 0.5: with 0.5 the cart takes ~3.8 s to settle (x converges at ~c2), and the
    # issue asks for <= 3 s.  Learning rates per second (the paper's 0.1 per sample at ~10 ms).
    'seesaw_paper': {
        'model_plant': 'seesaw_paper', 'main_pair': 1, 'c1': 5.0, 'c2': 4.0, 'phi_z': 15.0, 'z_max': 0.9425,
        'z_sign': -1, 'b1_sign': 1, 'phi1': 0.5, 'k_hat_init_n': 6.0, 'eta_theta_per_s': 50.0,
        'eta_k_per_s': 2.0, 'fnn_s1_range': 2.0, 'fnn_s1_dot_range': 10.0,
        'dsmc_gain_n': 5.0, 'dfsmc_gain_n': 10.0, 'dfsmc_phi': 1.0, 'smc_gain_n': 5.0, 'smc_phi': 0.5,
    },
    # eq. 36; theta main, x sub; the paper's c1 = 5, Z_upper = 0.9425, phi1 = 0.5.  c2 = 1 and
    # phi_z = 5 instead of 0.5 and 15: of 72 combinations tried (bench/, docs/seesaw_analysis.md) the
    # paper's pair did not settle within 10 s from 60 deg; sigma = -1 (b1 < 0 with this angle sign).
    'cart_pole': {
        'model_plant': 'cart_pole', 'main_pair': 0, 'c1': 5.0, 'c2': 1.0, 'phi_z': 5.0, 'z_max': 0.9425,
        'z_sign': -1, 'b1_sign': -1, 'phi1': 0.5, 'k_hat_init_n': 20.0, 'k_hat_max_n': 50.0,
        'eta_theta_per_s': 50.0, 'eta_k_per_s': 5.0, 'theta_max_n': 100.0,
        'fnn_s1_range': 5.0, 'fnn_s1_dot_range': 20.0,
        'dsmc_gain_n': 10.0, 'dfsmc_gain_n': 40.0, 'dfsmc_phi': 2.0, 'smc_gain_n': 10.0, 'smc_phi': 0.5,
    },
    # eq. 40; beam angle main, ball sub; the paper's c1 = 5, Z_upper = 0.9425; c2 = 2 and phi_z = 1
    # instead of 0.5 and 5 (settles in ~3.5 s instead of ~8 s from the paper's initial state).
    'ball_beam': {
        'model_plant': 'ball_beam', 'main_pair': 0, 'c1': 5.0, 'c2': 2.0, 'phi_z': 1.0, 'z_max': 0.9425,
        'z_sign': 1, 'b1_sign': 1, 'phi1': 0.5, 'k_hat_init_n': 20.0, 'k_hat_max_n': 100.0,
        'eta_theta_per_s': 50.0, 'eta_k_per_s': 5.0, 'theta_max_n': 200.0,
        'fnn_s1_range': 5.0, 'fnn_s1_dot_range': 20.0,
        'dsmc_gain_n': 20.0, 'dfsmc_gain_n': 50.0, 'dfsmc_phi': 2.0, 'smc_gain_n': 20.0, 'smc_phi': 0.5,
    },
    # eqs. 42-44; the rotor (x3, x4) is main (the paper's cart-main pairing has b1 = 0), the cart is
    # the sub pair, sigma = -1 (docs/control_law.md section 6.4).  The paper's c1 = 4.5; c2 = 0.1, phi_z = 0.3 and
    # z_max = 1.5 rad: with eps = 0.1 the rotor can push the cart with at most eps*sin(z), so the
    # cart is damped fastest with a large rotor swing (settles in ~27 s; c2 = 1, phi_z = 5 did not).
    'tora': {
        'model_plant': 'tora', 'main_pair': 1, 'c1': 4.5, 'c2': 0.1, 'phi_z': 0.3, 'z_max': 1.5,
        'z_sign': -1, 'b1_sign': 1, 'phi1': 0.5, 'k_hat_init_n': 2.0, 'k_hat_max_n': 10.0,
        'eta_theta_per_s': 10.0, 'eta_k_per_s': 1.0, 'theta_max_n': 20.0,
        'fnn_s1_range': 5.0, 'fnn_s1_dot_range': 20.0,
        'dsmc_gain_n': 2.0, 'dfsmc_gain_n': 5.0, 'dfsmc_phi': 2.0, 'smc_gain_n': 2.0, 'smc_phi': 0.5,
    },
}


# Simulated time per plant, s: the reproduction's durations (``--reproduce``) and the default of
# ``dsmfnnc-experiment --t-final``.  Long enough for the presets above to settle from the paper's
# initial state (tora ~27 s, cart_pole ~5 s, the seesaws < 3 s, ball_beam ~3.5 s).
T_FINAL_S: dict[str, float] = {
    'seesaw_lagrange': 6.0, 'seesaw_paper': 6.0, 'cart_pole': 10.0, 'ball_beam': 10.0, 'tora': 40.0,
}


def preset(plant_name: str, law: str, force_limit_n: float) -> dict[str, Any]:
    values = defaults()
    values.update(PRESETS[plant_name])
    values['law'] = law
    values['model_plant'] = plant_name
    values['force_limit_n'] = float(force_limit_n)
    return values
