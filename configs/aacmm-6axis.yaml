format: ccmma-arm
format_version: 1
name: aacmm-6axis
description: >-
  A six-axis portable articulated-arm CMM of the usual "2-2-2" layout: a swivel and a hinge at
  the base (shoulder), a roll of the upper arm and the elbow hinge, a roll of the forearm and the
  wrist hinge, then a probe held out from the wrist. Every axis is revolute and each is
  perpendicular to the one before it (nominal alpha alternating +-90 degrees).
assumptions:
  - "Dimensions are typical of a 2.5 m (reach) portable arm, not those of a particular instrument: base
    column 150 mm, upper arm 600 mm, forearm 550 mm, shoulder and elbow offsets 40 mm and 30 mm."
  - "Every joint is revolute with its axis perpendicular to the previous one (alpha = +-pi/2); beta is
    kept in the model for every joint (it is what makes a near-parallel pair identifiable) and the rank
    analysis decides which parameters a session can identify."
  - "Roll joints (q1, q3, q5) turn +-180 degrees, hinges +-150 degrees (q2 0..180 from the vertical is
    not modelled: the whole range is allowed)."
  - "The tool offset is a straight probe 120 mm long held 15 mm off the wrist hinge's axis: the tip
    is at (120, 0, 15) mm in the last frame."
joints:            # chain order; nominal MDH parameters, mm and rad (1.5707963267948966 = pi/2)
  - {type: revolute, name: q1, l: 0.0,  d: 150.0, alpha: 1.5707963267948966,  beta: 0.0, theta: 0.0, range_deg: [-180, 180]}
  - {type: revolute, name: q2, l: 40.0, d: 0.0,   alpha: -1.5707963267948966, beta: 0.0, theta: 0.0, range_deg: [-150, 150]}
  - {type: revolute, name: q3, l: 0.0,  d: 600.0, alpha: 1.5707963267948966,  beta: 0.0, theta: 0.0, range_deg: [-180, 180]}
  - {type: revolute, name: q4, l: 30.0, d: 0.0,   alpha: -1.5707963267948966, beta: 0.0, theta: 0.0, range_deg: [-150, 150]}
  - {type: revolute, name: q5, l: 0.0,  d: 550.0, alpha: 1.5707963267948966,  beta: 0.0, theta: 0.0, range_deg: [-180, 180]}
  - {type: revolute, name: q6, l: 0.0,  d: 0.0,   alpha: 0.0,                 beta: 0.0, theta: 0.0, range_deg: [-150, 150]}
tool_mm: [120.0, 0.0, 15.0]
