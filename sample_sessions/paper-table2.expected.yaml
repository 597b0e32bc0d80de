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
    value: 2.4824193148613833
    rtol: 0.02
    atol: 2.0e-05
  before.position.mean:
    value: 1.5329886856033745
    rtol: 0.02
    atol: 2.0e-05
  before.position.std:
    value: 0.39025797554554315
    rtol: 0.02
    atol: 2.0e-05
  before.length.max:
    value: 0.20429539107044548
    rtol: 0.02
    atol: 2.0e-05
  before.length.mean:
    value: 0.08690870720891376
    rtol: 0.02
    atol: 2.0e-05
  before.length.std:
    value: 0.05504135771334964
    rtol: 0.02
    atol: 2.0e-05
  after.position.max:
    value: 0.06361914633161801
    rtol: 0.02
    atol: 2.0e-05
  after.position.mean:
    value: 0.026943923327990057
    rtol: 0.02
    atol: 2.0e-05
  after.position.std:
    value: 0.011614597421414704
    rtol: 0.02
    atol: 2.0e-05
  after.length.max:
    value: 0.006215471894677194
    rtol: 0.02
    atol: 2.0e-05
  after.length.mean:
    value: 0.0022168139580568576
    rtol: 0.02
    atol: 2.0e-05
  after.length.std:
    value: 0.0014876496487132658
    rtol: 0.02
    atol: 2.0e-05
  after.max_spat:
    value: 0.06489671390558724
    rtol: 0.02
    atol: 2.0e-05
  objective_final:
    value: 0.43845522508523027
    rtol: 0.02
    atol: 1.0e-09
  errors.l2:
    value: 0.16403366645108033
    rtol: 0.02
    atol: 9.756500786384258e-05
  errors.alpha2:
    value: 0.003056516623579298
    rtol: 0.02
    atol: 1.552182812846117e-07
  errors.l3:
    value: -0.03697566339888704
    rtol: 0.02
    atol: 8.458698894010153e-05
  errors.alpha3:
    value: 0.0015290751681836289
    rtol: 0.02
    atol: 6.890937898271998e-07
  errors.beta3:
    value: -0.0008815381065627005
    rtol: 0.02
    atol: 8.250080903660696e-07
  errors.theta3:
    value: -0.00023407722193335103
    rtol: 0.02
    atol: 1.9013659157539255e-07
  errors.l4:
    value: 0.32888170940265304
    rtol: 0.02
    atol: 7.528670208308267e-05
  errors.theta4:
    value: 0.001810852898197084
    rtol: 0.02
    atol: 5.765153049165226e-07
