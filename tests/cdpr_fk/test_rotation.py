"""cdpr_fk.rotation: the inverse angular-velocity map against the inverse of E."""
import numpy as np


def test_angular_velocity_map_inverse_is_the_inverse():
    from cdpr_fk.rotation import angular_velocity_map, angular_velocity_map_inverse
    for angles in ([0.3, -0.4, 1.1], [-2.0, 1.2, 0.2], [0.0, 0.0, 0.0]):
        np.testing.assert_allclose(
            angular_velocity_map_inverse(angles) @ angular_velocity_map(angles), np.eye(3),
            atol=1e-14)
