# Tuned baselines (station/baselines.py). Written by apps/tune_baselines.py.
commands: [python -m apps.tune_baselines --quiet --control-period 0.008 0.05 --iterations
    30, python -m apps.tune_baselines --quiet --control-period 0.002 --methods admittance_tuned,
  python -m apps.tune_baselines --quiet --control-period 0.008 0.05 --presets paper_sign
    --iterations 30, python -m apps.tune_baselines --quiet --control-period 0.008
    0.05 --family reduced --methods admittance_tuned, python -m apps.tune_baselines
    --quiet --fidelity station --control-period 0.008, python -m apps.tune_baselines
    --fidelity station --control-period 0.008]
admittance_tuned:
  '0.002':
    paper:
      m: 1.1581261248578359e-06
      b: 1.0944291879906549e-09
      k: 1.7510867007850486
      cost: 0.003345173176280231
      evaluations: 1053
  '0.008':
    dead_1_tick:
      m: 0.00017419156164836058
      b: 0.0004445307165329855
      k: 16.461102575770074
      cost: 0.00578987173126296
      evaluations: 1056
    dead_2_ticks:
      m: 1000.0
      b: 4078.351734693564
      k: 88392969.71551871
      cost: 0.00964117374604011
      evaluations: 843
    hard_stop:
      m: 3.804183085039516e-05
      b: 1.910893852672458e-05
      k: 3.594912515584325
      cost: 0.003176479545916838
      evaluations: 1037
    lag_100ms:
      m: 1.6802259075828044e-05
      b: 1.58781348266575e-08
      k: 1.5878134826657435
      cost: 0.012812628564779167
      evaluations: 1069
    lag_10ms:
      m: 1000.0
      b: 1098.5258607675696
      k: 51209145.66161047
      cost: 0.0008607944633686782
      evaluations: 616
    lag_20ms:
      m: 1000.0
      b: 1247.0823219404294
      k: 83288791.1055214
      cost: 0.0008144744655375397
      evaluations: 782
    lag_250ms:
      m: 1.5589239604618758e-05
      b: 1.4731831426364726e-08
      k: 1.4731831426364728
      cost: 0.0924015583779831
      evaluations: 1049
    mismatch_minus_20:
      m: 0.00015794495142210498
      b: 0.0003133123886127529
      k: 14.925795326046506
      cost: 0.08454092037423712
      evaluations: 897
    mismatch_minus_5:
      m: 4.933670082189436e-05
      b: 3.680842223952154e-05
      k: 4.662318227669017
      cost: 0.021019601169024692
      evaluations: 1067
    mismatch_plus_20:
      m: 0.0012268840457209773
      b: 1.1594054232063234e-06
      k: 51.14390446806222
      cost: 0.07219360587313615
      evaluations: 650
    mismatch_plus_5:
      m: 0.000620320498480906
      b: 5.862028710644562e-07
      k: 58.62028195753362
      cost: 0.01892522396651484
      evaluations: 904
    noise_x10:
      m: 0.00028620414539861803
      b: 0.0015812923222559337
      k: 27.046291740169405
      cost: 0.01015620013099589
      evaluations: 1048
    noise_x3:
      m: 7.185600295271221e-05
      b: 0.0001701995647077676
      k: 6.790340027119917
      cost: 0.004312590980521457
      evaluations: 1033
    nominal:
      m: 3.8085303713953535e-05
      b: 2.3380999785492598e-05
      k: 3.599061200968609
      cost: 0.003176386780780758
      evaluations: 1117
    paper:
      m: 3.8085303713953535e-05
      b: 2.3380999785492598e-05
      k: 3.599061200968609
      cost: 0.003176386780780758
      evaluations: 1117
    paper_sign:
      m: 1000.0
      b: 2803.043304420704
      k: 94499999.99998724
      cost: 0.004248928653009058
      evaluations: 1070
    station:
      m: 0.006079733500132426
      b: 0.6002384458948459
      k: 574.533444313773
      cost: 0.05447804406960065
      evaluations: 488
    stiffness_varying_10:
      m: 7.594462387897613e-05
      b: 6.110933466441697e-05
      k: 7.1767669565632435
      cost: 0.023952661982216527
      evaluations: 1043
    velocity_rate:
      m: 1000.0
      b: 0.945
      k: 94500000.0
      cost: 0.02476372455720802
      evaluations: 1058
  '0.05':
    dead_1_tick:
      m: 985.9537658898807
      b: 2981.0714022172756
      k: 1482906.70078475
      cost: 0.027725810450166297
      evaluations: 944
    dead_2_ticks:
      m: 1000.0
      b: 8538.912792911371
      k: 1248228.5032300383
      cost: 0.08367333045654878
      evaluations: 1066
    hard_stop:
      m: 1000.0
      b: 1122.8623713597
      k: 1687309.2476804485
      cost: 0.006981358585834232
      evaluations: 943
    lag_100ms:
      m: 0.0527993230665891
      b: 0.29843935409631855
      k: 121.72490570517633
      cost: 0.016644248408994276
      evaluations: 1063
    lag_10ms:
      m: 0.43829167307736006
      b: 0.0004144065095638217
      k: 512.6835015573049
      cost: 0.019053624666580386
      evaluations: 1106
    lag_20ms:
      m: 1000.0
      b: 334.2935065129439
      k: 1264453.0664578388
      cost: 0.003926988807698841
      evaluations: 977
    lag_250ms:
      m: 998.7638665525552
      b: 16541.15283966552
      k: 4400111.3304440165
      cost: 0.044727495264833335
      evaluations: 828
    mismatch_minus_20:
      m: 0.00963355449342806
      b: 0.004388190359300109
      k: 14.98902484723636
      cost: 0.06245019837938161
      evaluations: 819
    mismatch_minus_5:
      m: 1000.0
      b: 1242.095823169202
      k: 1733055.007630554
      cost: 0.01721972912645049
      evaluations: 1003
    mismatch_plus_20:
      m: 997.6172937911173
      b: 0.9427483426326058
      k: 1710754.2462010535
      cost: 0.046104648829773484
      evaluations: 830
    mismatch_plus_5:
      m: 998.888290720235
      b: 377.9539231322511
      k: 1693688.5067680757
      cost: 0.014165293050285773
      evaluations: 672
    noise_x10:
      m: 0.057997623291021434
      b: 0.008249362712185026
      k: 98.03891664555115
      cost: 0.010446647766063119
      evaluations: 973
    noise_x3:
      m: 1000.0
      b: 895.6039764407502
      k: 1698554.6268517466
      cost: 0.007361102143267588
      evaluations: 1013
    nominal:
      m: 998.5834988809409
      b: 1121.1537186252883
      k: 1684916.829645556
      cost: 0.006981358589214659
      evaluations: 879
    paper:
      m: 998.5834988809409
      b: 1121.1537186252883
      k: 1684916.829645556
      cost: 0.006981358589214659
      evaluations: 879
    paper_sign:
      m: 0.032966291188983705
      b: 0.04803145096773613
      k: 57.42671553278589
      cost: 0.006859755576893099
      evaluations: 1051
    stiffness_varying_10:
      m: 998.7608476778145
      b: 1056.8570876980689
      k: 1712840.1002462883
      cost: 0.0188766764925691
      evaluations: 910
    velocity_rate:
      m: 1000.0
      b: 0.945
      k: 1836429.1937251303
      cost: 0.01362226842971059
      evaluations: 818
cfdl_mfac_tuned:
  '0.008':
    paper:
      eta: 1.2820727226317812
      rho: 0.2048951604031717
      lam: 0.013374392063808341
      mu: 3.9791163304229107
      epsilon: 0.0004751400400352657
      phi0: 0.017444389934361353
      iterations: 30
      cost: 0.0032512749925372258
      evaluations: 288
    paper_sign:
      eta: 0.2367284954836168
      rho: 0.08905259453529557
      lam: 19.57877706058386
      mu: 0.37617911332389853
      epsilon: 3.419162735419562e-05
      phi0: 9.707084510864654
      iterations: 30
      cost: 0.0040647202146262456
      evaluations: 128
  '0.05':
    paper:
      eta: 0.10342102956959202
      rho: 0.1833760585467217
      lam: 11.974722973310719
      mu: 0.6470017143260967
      epsilon: 4.5763130128963395e-06
      phi0: 2.0004949975130466
      iterations: 30
      cost: 0.007005443094763541
      evaluations: 96
    paper_sign:
      eta: 0.0419228665754773
      rho: 0.2989799682928893
      lam: 0.004373390655571662
      mu: 21.407402493678006
      epsilon: 3.13355886946128e-05
      phi0: 0.7534770395774321
      iterations: 30
      cost: 0.006733767105629342
      evaluations: 288
