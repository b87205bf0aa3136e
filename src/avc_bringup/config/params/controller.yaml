# Controller node (anc_controller/controller_node): modified FxLMS with Q(z).
/**:
  ros__parameters:
    method: modified
    taps_w: 32
    taps_q: 32
    s_hat_taps: 32
    mu_w: 0.01
    mu_q: 0.01
    control_subscribers: 2
