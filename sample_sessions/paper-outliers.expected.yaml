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
    value: 3.842873762503794
    rtol: 0.02
    atol: 2.0e-05
  after.position.mean:
    value: 0.06535395852888723
    rtol: 0.02
    atol: 2.0e-05
  after.position.std:
    value: 0.29663023060149324
    rtol: 0.02
    atol: 2.0e-05
  after.length.max:
    value: 0.06944064219260326
    rtol: 0.02
    atol: 2.0e-05
  after.length.mean:
    value: 0.016177059516804586
    rtol: 0.02
    atol: 2.0e-05
  after.length.std:
    value: 0.024921487840598625
    rtol: 0.02
    atol: 2.0e-05
  after.max_spat:
    value: 1.5478404821050933
    rtol: 0.02
    atol: 2.0e-05
  objective_final:
    value: 0.4123484009930949
    rtol: 0.02
    atol: 1.0e-09
  errors.l2:
    value: 0.1631686706332781
    rtol: 0.02
    atol: 0.0010260710429409296
  errors.alpha2:
    value: 0.0030518430057460224
    rtol: 0.02
    atol: 1.68449528552932e-06
  errors.l3:
    value: -0.0374573028209869
    rtol: 0.02
    atol: 0.000839253979563379
  errors.alpha3:
    value: 0.0015244904419187957
    rtol: 0.02
    atol: 7.048992419473032e-06
  errors.beta3:
    value: -0.0008711398459454911
    rtol: 0.02
    atol: 8.734635941315285e-06
  errors.theta3:
    value: -0.0002312422302540259
    rtol: 0.02
    atol: 1.9522789156792092e-06
  errors.l4:
    value: 0.3302034242371475
    rtol: 0.02
    atol: 0.0008058840348828746
  errors.theta4:
    value: 0.0018113202948200455
    rtol: 0.02
    atol: 5.82722826588863e-06
