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
    value: 2.5943366711917064
    rtol: 0.02
    atol: 2.0e-05
  before.position.mean:
    value: 1.5441265185667503
    rtol: 0.02
    atol: 2.0e-05
  before.position.std:
    value: 0.3747198340673816
    rtol: 0.02
    atol: 2.0e-05
  before.length.max:
    value: 0.5172008809686304
    rtol: 0.02
    atol: 2.0e-05
  before.length.mean:
    value: 0.16089426750251792
    rtol: 0.02
    atol: 2.0e-05
  before.length.std:
    value: 0.12301001644739676
    rtol: 0.02
    atol: 2.0e-05
  after.position.max:
    value: 0.06444596054101163
    rtol: 0.02
    atol: 2.0e-05
  after.position.mean:
    value: 0.026584056115419738
    rtol: 0.02
    atol: 2.0e-05
  after.position.std:
    value: 0.011539769300031453
    rtol: 0.02
    atol: 2.0e-05
  after.length.max:
    value: 0.008191251855151904
    rtol: 0.02
    atol: 2.0e-05
  after.length.mean:
    value: 0.0022866487348944513
    rtol: 0.02
    atol: 2.0e-05
  after.length.std:
    value: 0.0018158306775270692
    rtol: 0.02
    atol: 2.0e-05
  after.max_spat:
    value: 0.06773213801534257
    rtol: 0.02
    atol: 2.0e-05
  objective_final:
    value: 0.6872494583119155
    rtol: 0.02
    atol: 1.0e-09
  errors.alpha1:
    value: 1.6883142534321115e-05
    rtol: 0.02
    atol: 5.543868068889791e-07
  errors.l2:
    value: 0.16119823517809176
    rtol: 0.02
    atol: 9.158327190501969e-05
  errors.alpha2:
    value: 0.0030538014420342504
    rtol: 0.02
    atol: 1.186371671722288e-07
  errors.beta2:
    value: 0.0011138323038934392
    rtol: 0.02
    atol: 2.087513625398669e-06
  errors.l3:
    value: -0.0011809766465931694
    rtol: 0.02
    atol: 0.0001054722669933128
  errors.alpha3:
    value: 0.0015297236307554134
    rtol: 0.02
    atol: 5.271240927105823e-07
  errors.beta3:
    value: 4.358936608341363e-05
    rtol: 0.02
    atol: 1.8270866700024437e-06
  errors.theta3:
    value: -0.00023158074449458266
    rtol: 0.02
    atol: 1.4765951868294595e-07
  errors.l4:
    value: 0.32949039914186423
    rtol: 0.02
    atol: 6.223313345148249e-05
  errors.theta4:
    value: 0.0017922859788567131
    rtol: 0.02
    atol: 4.4399027228022166e-07
