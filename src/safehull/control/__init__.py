"""One follower's control law.

ESO (17), FTO (23)-(24), nominal (35)-(41), ECBF (48)-(61), QP (62).
"""
