"""PySPH equation, integrator step and integrator for the conduction comparison (imported only
when PySPH is installed; PySPH translates these methods' source to Cython, so they sit at module
level)."""

from pysph.sph.equation import Equation
from pysph.sph.integrator import Integrator
from pysph.sph.integrator_step import IntegratorStep


class ClearyMonaghanConduction(Equation):
    """dT_a/dt = 1/(rho_a c_a) sum_b V_b (k_a + k_b) F_ab (T_a - T_b) + q_a."""

    def initialize(self, d_idx, d_aT):
        d_aT[d_idx] = 0.0

    def loop(self, d_idx, s_idx, d_T, s_T, d_k, s_k, s_m, s_rho, d_aT, DWIJ, XIJ, R2IJ):
        if R2IJ > 1e-300:
            F = (DWIJ[0] * XIJ[0] + DWIJ[1] * XIJ[1] + DWIJ[2] * XIJ[2]) / R2IJ
            d_aT[d_idx] += (s_m[s_idx] / s_rho[s_idx]) * (d_k[d_idx] + s_k[s_idx]) * F * \
                (d_T[d_idx] - s_T[s_idx])

    def post_loop(self, d_idx, d_aT, d_rho, d_cp, d_q):
        d_aT[d_idx] = d_aT[d_idx] / (d_rho[d_idx] * d_cp[d_idx]) + d_q[d_idx]


class TemperatureEulerStep(IntegratorStep):
    def stage1(self, d_idx, d_T, d_aT, dt):
        d_T[d_idx] = d_T[d_idx] + dt * d_aT[d_idx]


class StaticEulerIntegrator(Integrator):
    """Explicit Euler without re-binning: the particles do not move."""

    def one_timestep(self, t, dt):
        self.compute_accelerations(0, False)
        self.stage1()
        self.do_post_stage(dt, 1)


class EulerUpdate(Equation):
    """T_a += dt dT_a/dt, as an equation of its own group (after the conduction group), so that
    one compiled SPHEvaluator call makes a whole explicit Euler step."""

    def post_loop(self, d_idx, d_T, d_aT, dt):
        d_T[d_idx] = d_T[d_idx] + dt * d_aT[d_idx]
