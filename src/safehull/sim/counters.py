"""What the simulation loop counts, and how a run ends: shared by the loop (which fills
them) and the metrics (which read them), so that the metrics need not import the loop."""

#: Layout of the counters array filled in the loop.
C_MIN_MARGIN = 0
C_MIN_MARGIN_T = 1
C_MIN_MARGIN_PAIR = 2
C_COLLISION_STEPS = 3
C_FIRST_COLLISION_T = 4
C_MAX_INPUT_VIOLATION = 5
C_QP_MODIFIED = 6
C_QP_INFEASIBLE = 7
C_QP_FAILED = 8
C_MAX_SLACK = 9
C_FOLLOWER_TICKS = 10
C_MAX_ROWS = 11
C_NONFINITE_T = 12
C_THRUST_SATURATED = 13
C_TILT_SATURATED = 14
C_MIN_BODY_Z = 15  # smallest R[2, 2] seen: the cosine of the largest tilt
C_ATTITUDE_TICKS = 16
C_QP_FALLBACK = 17  # the QP's certificate failed and its exact path gave the command
C_MIN_WALL = 18  # smallest clearance to a wall (m), when, and who (follower * K + barrier)
C_MIN_WALL_T = 19
C_MIN_WALL_WHO = 20
C_MIN_OBSTACLE = 21  # the same for obstacles
C_MIN_OBSTACLE_T = 22
C_MIN_OBSTACLE_WHO = 23
C_SENSING_OVERFLOW = 24  # control periods whose sensing lists did not fit (rows dropped)
C_SENSING_SPEED = 25  # control periods with a follower faster than the radius assumes
C_STALE_LINK_READS = 26  # follower-to-follower reads with nothing newer in the history window
C_MESSAGE_AGE_MAX = 27  # the oldest message a follower used, s (delay, loss, jitter)
C_FIRST_WALL_BREACH_T = 28  # first time a follower was inside a wall's margin, s (-1: never)
C_FIRST_OBSTACLE_BREACH_T = 29  # the same for obstacles
C_INFEASIBLE_PERIODS = 30  # infeasible periods begun (sim.infeasibility: one event each)
C_EVENTS_DROPPED = 31  # of those, not recorded in detail: the event table was full
N_COUNTERS = 32

#: Columns of the event table of infeasible periods (sim.infeasibility).
EV_START = 0  # time of the period's first infeasible tick, s
EV_END = 1  # time of its last infeasible tick, s
EV_FOLLOWER = 2  # the follower (0-based)
EV_TICKS = 3  # its infeasible ticks
EV_MAX_SLACK = 4  # the largest slack given up (control.follower's slack), m/s^2
EV_STATIC_KEPT = 5  # 1: the walls, obstacles and box had a common point at the first tick
EV_BOX = 6  # the box faces in the conflict, bit f for face f (+x, -x, +y, -y, +z, -z)
EV_SIZE = 7  # rows in the conflict (0 to MAX_CONFLICT); -1: the fast path saw none
EV_ROWS = 8  # EV_ROWS + r: conflicting row r: follower j >= 0, or -1 - b for barrier b
#: Room for control.qp_conflict.MAX_CONFLICT rows (Helly's number in R^3; a test checks).
CONFLICT_SLOTS = 4
EVENT_WIDTH = EV_ROWS + CONFLICT_SLOTS

#: How a run ended.
OK = 0
NONFINITE = 1
INTERRUPTED = 2  # Ctrl-C (or SIGTERM) between two chunks: the samples so far are kept
