format: ccmma-expected
format_version: 1
calibrate:
  seed: 0
  config: null
  arm: null
identified:
- l2
- alpha2
- l3
- alpha3
- beta3
- theta3
- l4
- theta4
values:
  before.position.max:
    value: 4.773023156187664
    rtol: 0.02
    atol: 2.0e-05
  before.position.mean:
    value: 1.477747347196593
    rtol: 0.02
    atol: 2.0e-05
  before.position.std:
    value: 0.48889307676242477
    rtol: 0.02
    atol: 2.0e-05
  before.length.max:
    value: 0.2246944663671684
    rtol: 0.02
    atol: 2.0e-05
  before.length.mean:
    value: 0.09975281783740841
    rtol: 0.02
    atol: 2.0e-05
  before.length.std:
    value: 0.06517339823781092
    rtol: 0.02
    atol: 2.0e-05
  after.position.max:
    value: 3.840898591939193
    rtol: 0.02
    atol: 2.0e-05
  after.position.mean:
    value: 0.06739263781337743
    rtol: 0.02
    atol: 2.0e-05
  after.position.std:
    value: 0.29599943005152046
    rtol: 0.02
    atol: 2.0e-05
  after.length.max:
    value: 0.06962296312235594
    rtol: 0.02
    atol: 2.0e-05
  after.length.mean:
    value: 0.016202751842069714
    rtol: 0.02
    atol: 2.0e-05
  after.length.std:
    value: 0.024218918513700633
    rtol: 0.02
    atol: 2.0e-05
  after.max_spat:
    value: 1.5451712335084908
    rtol: 0.02
    atol: 2.0e-05
  objective_final:
    value: 47.03393594001799
    rtol: 0.02
    atol: 1.0e-09
  errors.l2:
    value: 0.16051890412242517
    rtol: 0.02
    atol: 0.0010260710429409296
  errors.alpha2:
    value: 0.003063875187707558
    rtol: 0.02
    atol: 1.68449528552932e-06
  errors.l3:
    value: -0.03787820114734457
    rtol: 0.02
    atol: 0.000839253979563379
  errors.alpha3:
    value: 0.0016045062163621772
    rtol: 0.02
    atol: 7.048992419473032e-06
  errors.beta3:
    value: -0.0008859839917300008
    rtol: 0.02
    atol: 8.734635941315285e-06
  errors.theta3:
    value: -0.0002255288156268776
    rtol: 0.02
    atol: 1.9522789156792092e-06
  errors.l4:
    value: 0.325022916744341
    rtol: 0.02
    atol: 0.0008058840348828746
  errors.theta4:
    value: 0.0017984169878921142
    rtol: 0.02
    atol: 5.82722826588863e-06
