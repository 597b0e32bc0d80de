# An example specification (ccmma-spec v1) for the paper's arm (Wen et al. 2014: a vertical screw and
# three revolute joints, about 1.35 m of reach, a needle in conical seats).
#
# Assumptions (this arm has no published data sheet; the values below are ours, not a vendor's):
# - The arm's class is set by its published calibrated performance: after calibration the paper reports
#   position errors of at most 0.113 mm (mean 0.037) and length errors of at most 0.193 mm (mean 0.064)
#   over 100..900 mm on its 10-hole board. That is the class of economy portable arms with a
#   measuring range of 3 to 4 m, whose data sheets state single-point articulation and volumetric
#   length figures of 0.1 to 0.25 mm; a high-end 2.5 m arm states 0.02 to 0.05 mm and this arm
#   could not meet that.
# - L_DIA (a diameter, twice the largest distance from the centroid): twice the paper's largest
#   position error, rounded up: 2 x 0.113 mm ~ 0.25 mm.
# - E_UNI: MPE_E(L) = min(A + L / L_per_um, max) with A = 120 um and 1 um per 10 mm, capped at 250 um:
#   130 um at 100 mm, 210 um at 900 mm (the paper's largest length error, 193 um, lies under it at the
#   board's full length).
# - P_SIZE and P_FORM: the arm has no ball-probe figures; data sheets of arms of every class state
#   P_SIZE about 1/3 and P_FORM about 2/3 of L_DIA, so 80 and 160 um.
# - Test uncertainties (U, k = 2): length 10 um (the certified hole positions of a steel board,
#   U ~ 5 um per hole, combined for two holes, with 1 K of temperature uncertainty on 900 mm steel);
#   L_DIA 5 um (the form of the conical seat); P_SIZE 5 um (sphere certificate ~1 um, ball tip
#   certificate ~2 um, stem deflection); P_FORM 5 um (the sphere's form, its certificate).
# These numbers were chosen from the paper and the data-sheet classes above before any simulated
# session was checked against them (DESIGN.md, "Acceptance tests", gives the check).
format: ccmma-spec
format_version: 1
description: example MPEs for the paper's 4-joint arm (assumed; see the comments)
mpe:
  length_um: {A: 120.0, L_per_um: 10.0, max: 250.0}   # MPE_E(L) = min(A + L/L_per_um, max), L in mm
  ldia_um: 250.0
  psize_um: 80.0
  pform_um: 160.0
test_uncertainty_um: {length: 10.0, ldia: 5.0, psize: 5.0, pform: 5.0}
