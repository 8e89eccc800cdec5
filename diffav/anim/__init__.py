"""Animation on the body's skeleton: MPFB2 poses (:mod:`~diffav.anim.pose`) and Anny's shipped
walk cycle solved with two-bone IK (:mod:`~diffav.anim.walkcycle`). Below the photo job, which
uses them to repose avatars."""
