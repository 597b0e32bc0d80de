format: ccmma-arm
format_version: 1
name: ccmma-4dof
description: >-
  The EVA spacesuit mobility measuring arm of Wen et al. (2014): a vertical screw (joint 1,
  prismatic, reading z1 in mm) and three revolute joints about nominally parallel vertical axes.
assumptions:
  - "The paper does not give L0..L3; this config assumes L0 = 100, L1 = 600, L2 = 500, L3 = 150 mm."
  - "The screw's travel (range of joint 1) is assumed to be -500..500 mm."
  - "The tool offset is assumed zero: the needle tip is the origin of the last frame."
joints:            # chain order; nominal MDH parameters, mm and rad
  - {type: prismatic, name: z1, l: 100.0, d: 0.0,  alpha: 0.0, beta: 0.0, theta: 0.0, range: [-500.0, 500.0]}
  - {type: revolute,  name: q2, l: 600.0, d: 40.0, alpha: 0.0, beta: 0.0, theta: 0.0, range_deg: [-145, 145]}
  - {type: revolute,  name: q3, l: 500.0, d: 40.0, alpha: 0.0, beta: 0.0, theta: 0.0, range_deg: [-145, 145]}
  - {type: revolute,  name: q4, l: 150.0, d: -40.0, alpha: 0.0, beta: 0.0, theta: 0.0, range_deg: [-145, 145]}
tool_mm: [0.0, 0.0, 0.0]
