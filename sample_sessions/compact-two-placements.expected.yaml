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
    value: 0.07587924838713436
    rtol: 0.02
    atol: 2.0e-05
  after.position.mean:
    value: 0.025733336959714182
    rtol: 0.02
    atol: 2.0e-05
  after.position.std:
    value: 0.01094578122323315
    rtol: 0.02
    atol: 2.0e-05
  after.length.max:
    value: 0.005931004571337439
    rtol: 0.02
    atol: 2.0e-05
  after.length.mean:
    value: 0.0020211140022142774
    rtol: 0.02
    atol: 2.0e-05
  after.length.std:
    value: 0.0013771466060628417
    rtol: 0.02
    atol: 2.0e-05
  after.max_spat:
    value: 0.06708688561466794
    rtol: 0.02
    atol: 2.0e-05
  objective_final:
    value: 0.6363783883873528
    rtol: 0.02
    atol: 1.0e-09
  errors.alpha1:
    value: 0.0016476343240169784
    rtol: 0.02
    atol: 5.306705665063478e-07
  errors.l2:
    value: 0.0009682181857387508
    rtol: 0.02
    atol: 9.500883771753634e-05
  errors.alpha2:
    value: 0.00014740804863793815
    rtol: 0.02
    atol: 1.4487010817336612e-07
  errors.beta2:
    value: -0.00159739137206784
    rtol: 0.02
    atol: 1.5020953237087335e-06
  errors.l3:
    value: 0.024322483335374814
    rtol: 0.02
    atol: 6.793258238681966e-05
  errors.alpha3:
    value: 0.00031744286155954476
    rtol: 0.02
    atol: 5.816485834558976e-07
  errors.beta3:
    value: 0.0005291871767594173
    rtol: 0.02
    atol: 1.4043758200278515e-06
  errors.theta3:
    value: -0.0029861243462646547
    rtol: 0.02
    atol: 1.8613487392636765e-07
  errors.l4:
    value: 0.23798246873872567
    rtol: 0.02
    atol: 5.915077648013986e-05
  errors.theta4:
    value: -0.0014716656715760461
    rtol: 0.02
    atol: 4.892091242038227e-07
