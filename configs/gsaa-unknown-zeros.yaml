# Unknown encoder zeros: an arm freshly assembled (or with re-seated encoders) whose joint zero
# offsets are not known at all, so that the nominal arm is no starting point: LM from the nominal
# arm can end in a wrong basin. The theta half width is pi, the whole turn: every zero offset is
# representable. Lengths and the other angles keep the default box (+-1 mm, +-0.01 rad).
# The objective is 2*pi periodic in theta, and some sessions have equivalent solutions (l -> -l
# with theta + pi): the search may find either; `ccmma calibrate` reports the table in the box.
# Use: ccmma calibrate SESSION --config gsaa-unknown-zeros
format: ccmma-optimizer
format_version: 1
bounds:
  theta_rad: 3.141592653589793
