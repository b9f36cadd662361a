"""What an accelerometer at the geometric centre reads while the CoG moves inside the body.

The plant integrates the CoG; the IMU sits at the body's geometric centre (GC), at
−c(θ) from the CoG, where c(θ) (body FRD) is the CoG offset of the arm angles
(:func:`foldquad_core.geometry.cog_offset_m`, paper eq. 3). With p_GC = p_CoG − R c,
differentiating twice in the world frame and rotating back into the body:

    Rᵀ p̈_GC = Rᵀ p̈_CoG − (α×c + ω×(ω×c) + 2 ω×ċ + c̈)

so the specific force the IMU sees is the CoG's minus the bracket: the tangential
(α×c), centripetal (ω×(ω×c)), Coriolis (2 ω×ċ) and relative (c̈) accelerations of the
GC about the CoG. ċ and c̈ are zero while the arms are still; folding X → T moves c by
7.2 mm, so with the servos' 450 °/s the relative terms are a few cm/s² at most and
α×c dominates during manoeuvres (docs/estimation.md, "Sensor models").

Pure functions on plain floats (the SITL's per-tick path).
"""

from __future__ import annotations

Vec3 = tuple[float, float, float]


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def lever_arm_acceleration(omega_frd_rad_s: Vec3, alpha_frd_rad_s2: Vec3, cog_frd_m: Vec3,
                           cog_rate_frd_m_s: Vec3, cog_accel_frd_m_s2: Vec3) -> Vec3:
    """α×c + ω×(ω×c) + 2 ω×ċ + c̈: the CoG's acceleration relative to the GC, body FRD, m/s².

    Parameters
    ----------
    omega_frd_rad_s, alpha_frd_rad_s2 : 3 floats
        Body rates and angular acceleration, FRD.
    cog_frd_m : 3 floats
        c, the CoG relative to the GC, FRD, m.
    cog_rate_frd_m_s, cog_accel_frd_m_s2 : 3 floats
        ċ and c̈ as seen in the body (the arms moving), m/s and m/s².
    """
    w, c = omega_frd_rad_s, cog_frd_m
    tangential = _cross(alpha_frd_rad_s2, c)
    centripetal = _cross(w, _cross(w, c))
    coriolis = _cross(w, cog_rate_frd_m_s)
    r = cog_accel_frd_m_s2
    return (tangential[0] + centripetal[0] + 2.0 * coriolis[0] + r[0],
            tangential[1] + centripetal[1] + 2.0 * coriolis[1] + r[1],
            tangential[2] + centripetal[2] + 2.0 * coriolis[2] + r[2])


def gc_specific_force(cog_specific_force_frd_m_s2: Vec3, omega_frd_rad_s: Vec3, alpha_frd_rad_s2: Vec3,
                      cog_frd_m: Vec3, cog_rate_frd_m_s: Vec3, cog_accel_frd_m_s2: Vec3) -> Vec3:
    """The specific force at the GC (what the IMU reads), body FRD, m/s² (see the module docstring)."""
    f = cog_specific_force_frd_m_s2
    a = lever_arm_acceleration(omega_frd_rad_s, alpha_frd_rad_s2, cog_frd_m, cog_rate_frd_m_s,
                               cog_accel_frd_m_s2)
    return (f[0] - a[0], f[1] - a[1], f[2] - a[2])


def backward_derivatives(c_prev2: Vec3, c_prev: Vec3, c_now: Vec3, dt_s: float) -> tuple[Vec3, Vec3]:
    """ċ and c̈ from c at the last three physics steps (backward differences), m/s and m/s².

    ċ = (c_k − c_{k−1})/dt (centred half a step back), c̈ = (c_k − 2 c_{k−1} + c_{k−2})/dt²
    (one step back): the same one-step stencil as the CoG's acceleration and α, which the
    plant also takes from its last step.
    """
    inv, inv2 = 1.0 / dt_s, 1.0 / (dt_s * dt_s)
    rate = ((c_now[0] - c_prev[0]) * inv, (c_now[1] - c_prev[1]) * inv, (c_now[2] - c_prev[2]) * inv)
    acc = ((c_now[0] - 2.0 * c_prev[0] + c_prev2[0]) * inv2, (c_now[1] - 2.0 * c_prev[1] + c_prev2[1]) * inv2,
           (c_now[2] - 2.0 * c_prev[2] + c_prev2[2]) * inv2)
    return rate, acc


__all__ = ["backward_derivatives", "gc_specific_force", "lever_arm_acceleration"]
