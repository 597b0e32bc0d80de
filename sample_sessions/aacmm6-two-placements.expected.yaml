format: ccmma-expected
format_version: 1
calibrate:
  seed: 0
  config: null
  arm: null
identified:
- l1
- alpha1
- l2
- d2
- alpha2
- beta2
- l3
- d3
- alpha3
- beta3
- l4
- d4
- alpha4
- beta4
- l5
- d5
- alpha5
- beta5
- l6
- d6
- theta6
values:
  before.position.max:
    value: 4.541536479025168
    rtol: 0.02
    atol: 2.0e-05
  before.position.mean:
    value: 1.9597432859719681
    rtol: 0.02
    atol: 2.0e-05
  before.position.std:
    value: 0.8370376732392638
    rtol: 0.02
    atol: 2.0e-05
  before.length.max:
    value: 1.064680612926864
    rtol: 0.02
    atol: 2.0e-05
  before.length.mean:
    value: 0.3046676252140399
    rtol: 0.02
    atol: 2.0e-05
  before.length.std:
    value: 0.23701074545606501
    rtol: 0.02
    atol: 2.0e-05
  after.position.max:
    value: 0.07290192244097657
    rtol: 0.02
    atol: 2.0e-05
  after.position.mean:
    value: 0.029430345952353373
    rtol: 0.02
    atol: 2.0e-05
  after.position.std:
    value: 0.012173682165358652
    rtol: 0.02
    atol: 2.0e-05
  after.length.max:
    value: 0.012844067898214462
    rtol: 0.02
    atol: 2.0e-05
  after.length.mean:
    value: 0.004143223559447683
    rtol: 0.02
    atol: 2.0e-05
  after.length.std:
    value: 0.0029167959383052337
    rtol: 0.02
    atol: 2.0e-05
  after.max_spat:
    value: 0.08463462871640821
    rtol: 0.02
    atol: 2.0e-05
  objective_final:
    value: 0.4288441201435688
    rtol: 0.02
    atol: 1.0e-09
  errors.l1:
    value: -0.07990192260130245
    rtol: 0.02
    atol: 0.0001184802164403033
  errors.alpha1:
    value: -0.0002455748902121096
    rtol: 0.02
    atol: 2.3694306396527496e-07
  errors.l2:
    value: 0.01231943832779151
    rtol: 0.02
    atol: 0.0002150436950782126
  errors.d2:
    value: -0.024513269058691965
    rtol: 0.02
    atol: 0.00018054048769925314
  errors.alpha2:
    value: -0.00078920110447089
    rtol: 0.02
    atol: 2.3499445774899308e-07
  errors.beta2:
    value: -0.002524441575324972
    rtol: 0.02
    atol: 3.103987921945466e-07
  errors.l3:
    value: 0.027974750673845496
    rtol: 0.02
    atol: 0.00010731250785725052
  errors.d3:
    value: 0.07103330264061358
    rtol: 0.02
    atol: 0.00022104730850077523
  errors.alpha3:
    value: -0.0009672952703719553
    rtol: 0.02
    atol: 7.316721180197803e-07
  errors.beta3:
    value: 0.0019992644186804455
    rtol: 0.02
    atol: 1.9918225870120982e-07
  errors.l4:
    value: -0.17705407674299548
    rtol: 0.02
    atol: 0.0005869574183838785
  errors.d4:
    value: 0.0038724847146295615
    rtol: 0.02
    atol: 0.000593331052066375
  errors.alpha4:
    value: -0.0011792471698596426
    rtol: 0.02
    atol: 1.0750695915311509e-06
  errors.beta4:
    value: 0.0003532135466530206
    rtol: 0.02
    atol: 1.0463986381801516e-06
  errors.l5:
    value: -0.07088377955698978
    rtol: 0.02
    atol: 0.00011080628988571775
  errors.d5:
    value: -0.0018097833530658313
    rtol: 0.02
    atol: 0.00020036281950031252
  errors.alpha5:
    value: -6.247445122585461e-05
    rtol: 0.02
    atol: 1.2132251896760478e-06
  errors.beta5:
    value: 0.000234312614960711
    rtol: 0.02
    atol: 1.5828963438272235e-06
  errors.l6:
    value: 0.06951968381117293
    rtol: 0.02
    atol: 0.00012152215909853576
  errors.d6:
    value: 0.03448618458516102
    rtol: 0.02
    atol: 0.00011913634076286657
  errors.theta6:
    value: -0.00032033286508507665
    rtol: 0.02
    atol: 9.670370696778895e-07
