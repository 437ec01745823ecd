"""The optional velocity terms after the projection: vorticity confinement (eq. 15-16) and XSPH
viscosity (eq. 17). Each is compiled only where the scene switches it on."""

import taichi as ti


@ti.data_oriented
class OptionalTerms:
    """Part of PBFSolver: velocity terms over its neighbour lists."""

    @ti.kernel
    def compute_vorticity(self, nbrs: ti.template()):
        """omega_i = sum_j V_j v_ij x grad_j W_ij (eq. 15)."""
        for i in range(self.live()):
            omega = ti.Vector.zero(ti.f32, 3 if ti.static(self.dim == 3) else 1)
            self.vorticity[i] = self.pair_sum(nbrs, self.predicted, i, omega, self.omega_term,
                                              True)

    @ti.func
    def omega_term(self, i, j, live, w, g, tie: ti.template()):
        """V_j v_ij x grad_j W_ij (eq. 15), grad_j W_ij = -g; a scalar (z) in 2D."""
        v_ij = self.velocities[j] - self.velocities[i]
        vol = self.rest_volume / ti.max(self.density_ratio[j], 1e-3)
        term = ti.Vector.zero(ti.f32, 3 if ti.static(self.dim == 3) else 1)
        if ti.static(self.dim == 3):
            term = vol * v_ij.cross(-g)
        else:
            term[0] = vol * (v_ij[0] * -g[1] - v_ij[1] * -g[0])
        return term

    @ti.kernel
    def apply_vorticity_confinement(self, nbrs: ti.template(), dt: ti.f32):
        """f_i = epsilon (N x omega_i), N = eta/|eta|, eta = grad |omega| (eq. 16)."""
        for i in range(self.live()):
            eta = self.pair_sum(nbrs, self.predicted, i, ti.Vector.zero(ti.f32, self.dim),
                                self.eta_term, True)
            if eta.norm() > 1e-9:
                big_n = eta / eta.norm()
                omega = self.vorticity[i]
                force = ti.Vector.zero(ti.f32, self.dim)
                if ti.static(self.dim == 3):
                    force = big_n.cross(omega)
                else:
                    force = ti.Vector([big_n[1] * omega[0], -big_n[0] * omega[0]])
                self.deltas[i] = dt * self.terms.vorticity_epsilon * force
            else:
                self.deltas[i] = ti.zero(eta)
        for i in range(self.live()):
            self.velocities[i] += self.deltas[i]

    @ti.func
    def eta_term(self, i, j, live, w, g, tie: ti.template()):
        return self.rest_volume / ti.max(self.density_ratio[j], 1e-3) * self.vorticity[j].norm() * g

    @ti.kernel
    def apply_xsph_viscosity(self, nbrs: ti.template()):
        """v_i += c sum_j V_j (v_j - v_i) W_ij (eq. 17, volume-weighted)."""
        for i in range(self.live()):
            dv = self.pair_sum(nbrs, self.predicted, i, ti.Vector.zero(ti.f32, self.dim),
                               self.xsph_term, False)
            self.deltas[i] = self.terms.viscosity_c * dv
        for i in range(self.live()):
            self.velocities[i] += self.deltas[i]

    @ti.func
    def xsph_term(self, i, j, live, w, g, tie: ti.template()):
        weight = ti.select(live, self.rest_volume / ti.max(self.density_ratio[j], 1e-3) * w, 0.0)
        return weight * (self.velocities[j] - self.velocities[i])
