"""Things that move: waypoint paths, the repulsive field, robot dynamics.

Paths (moving sources and obstacles) follow their waypoints at constant speed
and rest at the last one (docs/model.md §9). Robots are unit-mass double integrators
(docs/model.md §8, paper eq. 10):

    F = -k_p (p - c) - k_v v + sum_obstacles F_rep,   |F| <= a_max
    v += F dt;  p += v dt;  p clamped into the domain, the velocity component
    into the wall set to 0.

F_rep is Ge & Cui's velocity-aware repulsive force (paper eqs. 6-9) with the
stopping distance of docs/model.md §9 rho_m = v_RO^2 / (2 a_max) and full braking where
rho_s - rho_m <= 0 (collision unavoidable).
"""


import taichi as ti

vec2 = ti.types.vector(2, ti.f64)


@ti.func
def path_state(W: ti.template(), NW: ti.template(), speed, b, k, t):
    """Position and velocity at time t of path k of member b.

    W[b, k, m] is waypoint m (of NW[b, k]); the path starts at W[b, k, 0].
    """
    n = NW[b, k]
    pos = vec2(W[b, k, 0, 0], W[b, k, 0, 1])
    vel = vec2(0.0, 0.0)
    remaining = speed * t
    done = False
    for m in range(n - 1):
        if not done:
            a = vec2(W[b, k, m, 0], W[b, k, m, 1])
            e = vec2(W[b, k, m + 1, 0], W[b, k, m + 1, 1])
            seg = (e - a).norm()
            if remaining < seg:
                d = (e - a) / seg
                pos = a + remaining * d
                vel = speed * d
                done = True
            else:
                remaining -= seg
                pos = e
    return pos, vel


@ti.func
def repulsive_force(p, v, po, vo, radius, rho_0, eta, a_max):
    """F_rep of one obstacle on one robot, and 1 when collision is unavoidable.

    All arguments are f64 vectors/scalars; see the module docstring.
    """
    f = vec2(0.0, 0.0)
    unavoidable = 0
    rel = po - p
    d_c = rel.norm()
    if d_c > 1e-12:
        n = rel / d_c
        v_rel = v - vo
        v_ro = v_rel.dot(n)
        if v_ro > 0.0:
            rho_s = d_c - radius
            rho_m = v_ro * v_ro / (2.0 * a_max)
            gap = rho_s - rho_m
            if gap <= 0.0:
                f = -a_max * n
                unavoidable = 1
            elif gap < rho_0:
                perp = v_rel - v_ro * n
                v_perp = perp.norm()
                n_perp = vec2(0.0, 0.0)
                if v_perp > 0.0:
                    n_perp = perp / v_perp
                g2 = gap * gap
                f = (-eta / g2 * (1.0 + v_ro / a_max)) * n \
                    + (eta * v_ro * v_perp / (d_c * a_max * g2)) * n_perp
    return f, unavoidable


@ti.func
def pd_force(p, v, goal, k_p, k_v):
    """The damped double integrator's law (docs/model.md §8): a pull to the
    goal and a drag, -k_p (p - goal) - k_v v, before avoidance and saturation."""
    return -k_p * (p - goal) - k_v * v


@ti.func
def saturate(f, a_max):
    n = f.norm()
    out = f
    if n > a_max:
        out = f * (a_max / n)
    return out


@ti.func
def integrate(p, v, f, dt, Lx, Ly):
    """Semi-implicit Euler and the domain clamp of docs/model.md §8."""
    v_new = v + f * dt
    p_new = p + v_new * dt
    L = ti.Vector([Lx, Ly])
    for a in ti.static(range(2)):  # a wall stops the motion into it, not along it
        if p_new[a] < 0.0:
            p_new[a] = 0.0
            v_new[a] = ti.max(v_new[a], 0.0)
        if p_new[a] > L[a]:
            p_new[a] = L[a]
            v_new[a] = ti.min(v_new[a], 0.0)
    return p_new, v_new
