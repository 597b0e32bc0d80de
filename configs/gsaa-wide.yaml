# Wide search box: joint zero offsets up to +-0.5 rad (an arm whose encoders were re-seated).
format: ccmma-optimizer
format_version: 1
bounds:
  theta_rad: 0.5
