format: ccmma-expected
format_version: 1
calibrate:
  seed: 0
  config: null
  arm: null
identified:
- alpha1
- l2
- alpha2
- beta2
- l3
- alpha3
- beta3
- theta3
- l4
- theta4
values:
  before.position.max:
    value: 1.6591436009546425
    rtol: 0.02
    atol: 2.0e-05
  before.position.mean:
    value: 1.1368711413803114
    rtol: 0.02
    atol: 2.0e-05
  before.position.std:
    value: 0.30623113168548954
    rtol: 0.02
    atol: 2.0e-05
  before.length.max:
    value: 0.8938206185284798
    rtol: 0.02
    atol: 2.0e-05
  before.length.mean:
    value: 0.24525986427566204
    rtol: 0.02
    atol: 2.0e-05
  before.length.std:
    value: 0.20063694815730995
    rtol: 0.02
    atol: 2.0e-05
  after.position.max:
    value: 0.07587924838235023
    rtol: 0.02
    atol: 2.0e-05
  after.position.mean:
    value: 0.025733336959755184
    rtol: 0.02
    atol: 2.0e-05
  after.position.std:
    value: 0.010945781223160166
    rtol: 0.02
    atol: 2.0e-05
  after.length.max:
    value: 0.005931004570371101
    rtol: 0.02
    atol: 2.0e-05
  after.length.mean:
    value: 0.002021114002828976
    rtol: 0.02
    atol: 2.0e-05
  after.length.std:
    value: 0.001377146605068857
    rtol: 0.02
    atol: 2.0e-05
  after.max_spat:
    value: 0.06708688561282088
    rtol: 0.02
    atol: 2.0e-05
  objective_final:
    value: 0.6363783883873843
    rtol: 0.02
    atol: 1.0e-09
  errors.alpha1:
    value: 0.0016476343239809012
    rtol: 0.02
    atol: 5.306705665063478e-07
  errors.l2:
    value: 0.000968218111590468
    rtol: 0.02
    atol: 9.500883771753634e-05
  errors.alpha2:
    value: 0.00014740804863156294
    rtol: 0.02
    atol: 1.4487010817336612e-07
  errors.beta2:
    value: -0.0015973913736544538
    rtol: 0.02
    atol: 1.5020953237087335e-06
  errors.l3:
    value: 0.024322483311269807
    rtol: 0.02
    atol: 6.793258238681966e-05
  errors.alpha3:
    value: 0.00031744286174864074
    rtol: 0.02
    atol: 5.816485834558976e-07
  errors.beta3:
    value: 0.0005291871755460072
    rtol: 0.02
    atol: 1.4043758200278515e-06
  errors.theta3:
    value: -0.002986124346262639
    rtol: 0.02
    atol: 1.8613487392636765e-07
  errors.l4:
    value: 0.23798246874132548
    rtol: 0.02
    atol: 5.915077648013986e-05
  errors.theta4:
    value: -0.0014716656716572184
    rtol: 0.02
    atol: 4.892091242038227e-07
