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
- theta3
- l4
- d4
- alpha4
- theta4
- l5
- d5
- alpha5
- beta5
- l6
- d6
- alpha6
- beta6
- l7
- d7
- alpha7
values:
  before.position.max:
    value: 5.524367472884338
    rtol: 0.02
    atol: 2.0e-05
  before.position.mean:
    value: 2.721703207007011
    rtol: 0.02
    atol: 2.0e-05
  before.position.std:
    value: 1.0726874987239037
    rtol: 0.02
    atol: 2.0e-05
  before.length.max:
    value: 2.0414324205701746
    rtol: 0.02
    atol: 2.0e-05
  before.length.mean:
    value: 0.5803841397831889
    rtol: 0.02
    atol: 2.0e-05
  before.length.std:
    value: 0.4241450136317159
    rtol: 0.02
    atol: 2.0e-05
  after.position.max:
    value: 0.07848771481465103
    rtol: 0.02
    atol: 2.0e-05
  after.position.mean:
    value: 0.028618241823067683
    rtol: 0.02
    atol: 2.0e-05
  after.position.std:
    value: 0.012362730915112911
    rtol: 0.02
    atol: 2.0e-05
  after.length.max:
    value: 0.015623378944042088
    rtol: 0.02
    atol: 2.0e-05
  after.length.mean:
    value: 0.0043189416337814585
    rtol: 0.02
    atol: 2.0e-05
  after.length.std:
    value: 0.003156663249265111
    rtol: 0.02
    atol: 2.0e-05
  after.max_spat:
    value: 0.07814362482358443
    rtol: 0.02
    atol: 2.0e-05
  objective_final:
    value: 0.4663038982771637
    rtol: 0.02
    atol: 1.0e-09
  errors.l1:
    value: 0.10500472385335084
    rtol: 0.02
    atol: 0.0001245880339552493
  errors.alpha1:
    value: -0.002548155511573265
    rtol: 0.02
    atol: 2.18560402412107e-07
  errors.l2:
    value: 0.13867655881140745
    rtol: 0.02
    atol: 0.0002052554013321634
  errors.d2:
    value: 0.0330706517501387
    rtol: 0.02
    atol: 0.00017301332927769026
  errors.alpha2:
    value: 0.0014934455157150806
    rtol: 0.02
    atol: 2.2901731510679095e-07
  errors.beta2:
    value: -0.0008183578622664036
    rtol: 0.02
    atol: 2.9387840176269573e-07
  errors.l3:
    value: 0.017392560511740977
    rtol: 0.02
    atol: 0.00010297327547421495
  errors.d3:
    value: -0.01052722013133801
    rtol: 0.02
    atol: 0.000200576871293736
  errors.alpha3:
    value: -0.0008425965553777819
    rtol: 0.02
    atol: 6.23009473059522e-07
  errors.theta3:
    value: -0.0007775134851315114
    rtol: 0.02
    atol: 2.0011470068072773e-07
  errors.l4:
    value: 0.12303400806836806
    rtol: 0.02
    atol: 0.0005162104155665306
  errors.d4:
    value: 0.06205947898908541
    rtol: 0.02
    atol: 0.0005503902055525807
  errors.alpha4:
    value: 0.0018054990990980342
    rtol: 0.02
    atol: 9.341260747824431e-07
  errors.theta4:
    value: 0.0027857825345319965
    rtol: 0.02
    atol: 8.870113991710175e-07
  errors.l5:
    value: -0.09146591657929422
    rtol: 0.02
    atol: 0.00010464612467167483
  errors.d5:
    value: -0.03969632710424868
    rtol: 0.02
    atol: 0.0001931087006267595
  errors.alpha5:
    value: 8.156538343598288e-05
    rtol: 0.02
    atol: 1.0049274069513957e-06
  errors.beta5:
    value: -0.00291097240102727
    rtol: 0.02
    atol: 1.136814447472697e-06
  errors.l6:
    value: -0.1665524162075611
    rtol: 0.02
    atol: 0.0004941139393006097
  errors.d6:
    value: 0.010936324039555082
    rtol: 0.02
    atol: 0.0004963393302427695
  errors.alpha6:
    value: -0.0007929886344853472
    rtol: 0.02
    atol: 4.847071091894223e-06
  errors.beta6:
    value: 0.0003629376072402282
    rtol: 0.02
    atol: 4.800441625930051e-06
  errors.l7:
    value: 0.01494836251887729
    rtol: 0.02
    atol: 0.00010230965994530893
  errors.d7:
    value: 0.07818960564810756
    rtol: 0.02
    atol: 0.00010782416311557566
  errors.alpha7:
    value: 0.00025119283144874207
    rtol: 0.02
    atol: 1.022298940252587e-06
