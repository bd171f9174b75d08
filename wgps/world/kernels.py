"""The World's Warp kernels: the actuation of a control step and the end-effector terms of the state.

Both are differentiable: the analytic dynamics (:mod:`wgps.dynamics.analytic`) record them on a ``wp.Tape``.
"""

import warp as wp


@wp.kernel
def actuate(
    u: wp.array2d[float],
    gravity_f: wp.array[float],
    arm_dofs: wp.array2d[int],
    effort: wp.array[float],
    gravity_scale: float,
    finger_dofs: wp.array2d[int],
    finger_f: float,
    joint_f: wp.array[float],
):
    """joint_f of world w's arm joint j = clip(u[w, j]) + gravity_scale g(q); its fingers' = finger_f."""
    w, j = wp.tid()
    dof = arm_dofs[w, j]
    tau = wp.clamp(u[w, j], -effort[j], effort[j])
    joint_f[dof] = tau + gravity_scale * gravity_f[dof]
    if j < 2:
        joint_f[finger_dofs[w, j]] = finger_f


@wp.kernel
def eef_state(
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
    body_com: wp.array[wp.vec3],
    hand_body: wp.array[int],
    points_local: wp.array[wp.vec3],
    target_points: wp.array2d[wp.vec3],
    out: wp.array2d[float],
):
    """out[w] = [p_k - target_k (3 x 3), dp_k/dt (3 x 3)] with p_k the gripper points in the world."""
    w, k = wp.tid()
    b = hand_body[w]
    X = body_q[b]
    p = wp.transform_point(X, points_local[k])
    qd = body_qd[b]
    r = p - wp.transform_point(X, body_com[b])
    v = wp.spatial_top(qd) + wp.cross(wp.spatial_bottom(qd), r)
    e = p - target_points[w, k]
    for i in range(3):
        out[w, 3 * k + i] = e[i]
        out[w, 9 + 3 * k + i] = v[i]
