format: ccmma-arm
format_version: 1
name: aacmm-7axis
description: >-
  A seven-axis portable articulated-arm CMM of the "2-2-3" layout: the six axes of aacmm-6axis
  (swivel and shoulder hinge, upper-arm roll and elbow hinge, forearm roll and wrist hinge) and a
  seventh, the roll of the probe handle, with the probe held off that last axis. Every axis is
  revolute and each is perpendicular to the one before it (nominal alpha alternating +-90 degrees).
assumptions:
  - "Dimensions are typical of a 2.5 m (reach) portable arm, not those of a particular instrument: base
    column 150 mm, upper arm 600 mm, forearm 550 mm, shoulder and elbow offsets 40 mm and 30 mm, wrist
    to handle roll 80 mm."
  - "Every joint is revolute with its axis perpendicular to the previous one (alpha = +-pi/2); beta is
    kept in the model for every joint and the rank analysis decides which parameters a session can
    identify."
  - "Roll joints (q1, q3, q5, q7) turn +-180 degrees, hinges +-150 degrees."
  - "The tool offset is a probe 100 mm along the handle roll axis and 30 mm off it (a straight probe on
    the axis would make the last roll's zero unobservable): tip at (30, 0, 100) mm in the last frame."
joints:            # chain order; nominal MDH parameters, mm and rad (1.5707963267948966 = pi/2)
  - {type: revolute, name: q1, l: 0.0,  d: 150.0, alpha: 1.5707963267948966,  beta: 0.0, theta: 0.0, range_deg: [-180, 180]}
  - {type: revolute, name: q2, l: 40.0, d: 0.0,   alpha: -1.5707963267948966, beta: 0.0, theta: 0.0, range_deg: [-150, 150]}
  - {type: revolute, name: q3, l: 0.0,  d: 600.0, alpha: 1.5707963267948966,  beta: 0.0, theta: 0.0, range_deg: [-180, 180]}
  - {type: revolute, name: q4, l: 30.0, d: 0.0,   alpha: -1.5707963267948966, beta: 0.0, theta: 0.0, range_deg: [-150, 150]}
  - {type: revolute, name: q5, l: 0.0,  d: 550.0, alpha: 1.5707963267948966,  beta: 0.0, theta: 0.0, range_deg: [-180, 180]}
  - {type: revolute, name: q6, l: 80.0, d: 0.0,   alpha: -1.5707963267948966, beta: 0.0, theta: 0.0, range_deg: [-150, 150]}
  - {type: revolute, name: q7, l: 0.0,  d: 0.0,   alpha: 0.0,                 beta: 0.0, theta: 0.0, range_deg: [-180, 180]}
tool_mm: [30.0, 0.0, 100.0]
