# crank_sim tune-damper: rubber damper tuned for the torsional response,
# 1000-6000 rpm, load 1 (orders).
# Den Hartog start: f_n 667.0 Hz, modal inertia 0.006317 kg m^2, mu 0.317.
# Use: crank_sim simulate --config tuned_damper.yaml ...  (other keys: defaults)
/**/crank_sim:
  ros__parameters:
    k_TVD: 44509.29016945584
    c_TVD: 0.8996772161423189
