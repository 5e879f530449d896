"""The paper's numbers the bench reuses, said once (Sensors 2014, "optimal design of the rotating
angular rate of the RSINS"; the text is in seeds/).

* Section 4 (numerical simulations, Tables 5-7): the rotating rates 7.2, 21.6, 45 and 64.8 °/s —
  21.6, 64.8 and 7.2 °/s are the Section 3 optimal rates of error Groups 1-3 (Table 4), 45 °/s
  is added for comparison.
* Section 5 (experimental study): the river trial on the Songhuajiang (Songhua river) in Harbin.
  The paper gives no coordinates; the bench puts the site at 45.7° N, 126.6° E, on the ellipsoid
  (height 0 m: the campaign file, the simulations and the virtual world all navigate there; the
  city lies some 150 m above sea level, which changes gravity by 5e-5 and nothing else here).

Other numbers of the paper stay with the code they define: the Schuler period of Section 5.2 in
``nav.earth.SCHULER_PERIOD_S``, the rate design of Section 3 in ``nav.rate_design``.
"""
from __future__ import annotations

PAPER_RATES_DPS = (7.2, 21.6, 45.0, 64.8)  # Section 4, Tables 5-7

HARBIN_LAT_DEG = 45.7  # Section 5: the Songhua river trial site, Harbin
HARBIN_LON_DEG = 126.6
HARBIN_HEIGHT_M = 0.0  # ellipsoidal
