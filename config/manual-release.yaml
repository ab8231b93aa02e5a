# A master-switch profile (issue 24): the release test on the lab crane. The operator holds the enable
# (deadman) button from 0.5 s, pushes the trolley's lever to full deflection (the rated speed,
# limits.rated_speed_m_s) at 1 s, lets it go to zero at 5 s and releases the enable button at 6 s; the run
# ends at 14 s. `sim-drive --master-switch config/manual-release.yaml` plays it on the bus (dbc protocol),
# `cranegw demo --manual config/manual-release.yaml --json` runs it in lockstep with the gateway and reports
# the release figures. Keys: cranegw/config/profile.py. Deflections are fractions −1 … 1 of the rated speed;
# an axis a step does not name stands still.
end_s: 14.0
steps:
  - {t_s: 0.0, enable: false}
  - {t_s: 0.5, enable: true}
  - {t_s: 1.0, enable: true, trolley: 1.0}
  - {t_s: 5.0, enable: true, trolley: 0.0}
  - {t_s: 6.0, enable: false}
