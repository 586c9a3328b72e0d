// The MOONS controller in the original's order, in float64, one configuration at a time.
//
// A scalar port of jaxknn/simulator/sequential.py (its docstrings give the rules; the stages
// here carry the same names): within each time step the robots take their turns in layout
// order, each visits its neighbour slots in the original's order and runs new deadlock -> end
// deadlock -> status change -> repulsion zone -> arrived -> release, changing the flags of the
// priority layer in place; then advance moves every robot from the flags it had at the end of
// its own turn. The operations are those of the JAX code in the same order (no FMA: the
// original computes in Python floats), so the two differ only by the last bits where XLA
// fuses a multiply-add.
//
// What the scalar code skips, exactly: all three collision points of a robot lie within l2/2
// of its mid-arm point (they are the ends and the middle of its second arm), so two robots'
// points are at least |mid_i - mid_j| - l2 apart. A slot farther than that from every zone
// (7.8 mm: status change, touching; 7.5 mm: repulsion; 12.8 mm: apart) has those results
// known without its nine distances, and the closest approach is looked at only where it can
// lower the configuration's running minimum. The deadlock test (which has no distance limit)
// is computed only where the rules read it. Configurations run in parallel threads.
//
// Entry point (C ABI, for ctypes): jaxknn_sequential_f64, see the end of this file.

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <limits>
#include <thread>
#include <vector>

namespace {

// ---- the controller's constants (jaxknn.simulator.controller; the same expressions) ----
constexpr double kPi = 3.141592653589793;
constexpr double DT = 0.25;
constexpr double VMIN_A = 2 * kPi * 0.73 / 60;
constexpr double VMAX_A = 2 * kPi * 2.78 / 60;
constexpr double VMIN_B = 2 * kPi * 0.98 / 60;
constexpr double VMAX_B = 2 * kPi * 3.75 / 60;
constexpr double K_ATTR = 0.2;
constexpr double CONST_ATTRACTIVE = 1.8;
constexpr double ATTR_TOL_A = 0.019;
constexpr double ATTR_TOL_B = 0.025;
constexpr double K_REP = 0.2;
constexpr double CSTE_FORCE = 6.2;
constexpr double D2_SQ = 9.0;
constexpr double Z_ON = 7.5;
constexpr double Z_OFF = 3.5;
constexpr double GUARD_FLOOR = 0.01;
constexpr double STALL_SPEED = 0.08;
constexpr double STALL_FAR = 0.05;
constexpr int MEAN_WINDOW = 6;
constexpr int BUFFER = MEAN_WINDOW + 1;
constexpr double ARRIVE_IN = 0.025;
constexpr double ARRIVE_OUT = 0.035;
constexpr double STATUS_ZONE = 6.8;
constexpr double STATUS_MARGIN = 1.0;
constexpr double STOP_DEADLOCK = 6.0 + STATUS_ZONE;
constexpr int DEADLOCK_FROM_STEP = 10;
constexpr double REPULSIVE_TARGET_FACTOR = 2.4;
constexpr double LABEL_TOL = 0.08;
constexpr int CHAIN_DEPTH_SEQ = 8;
// Slack of the distance bounds (mm): far above the rounding of coordinates of a few hundred mm.
constexpr double BOUND_SLACK = 1e-6;

enum Point { ELBOW = 0, MID = 1, TIP = 2 };

struct Xy {
  double x, y;
};

// A robot's collision points at step t and the sines and cosines they came from.
struct Pose {
  Xy p[3];  // elbow, mid-arm, tip
  double ca, sa, cs, ss;  // cos / sin of a and of s = a + b + pi
};

// The priority layer's flags of one robot (sequential.Flags).
struct Flags {
  bool attracted;  // statusForceAttr == ON
  bool moving;     // statusArr == ON (not arrived)
  int32_t yield_to;  // the robot it yields to, -1 none
  int32_t pair;      // 0 none, else 1 + the robot that formed the pair
  double mem_pr, pseudo, rt_x, rt_y;
};

// What advance reads of a robot's turn (sequential.TurnResult, less what is summed at once).
struct Turn {
  bool attracted;
  int32_t pair;
  double pseudo, rt_x, rt_y, fx, fy;
};

// Joint state and speed memories of one robot (sequential.Motion).
struct Motion {
  double a, b, va, vb, mean_a, mean_b, add_a, add_b;
  double buf_a[BUFFER], buf_b[BUFFER];  // the last commanded rates, a ring, oldest at Run::head_
  int32_t conv_since;
};

// The arrival test of a robot's turn: |b - b*| below ARRIVE_IN, above ARRIVE_OUT (assigned).
struct Arrival {
  bool in, out;
};

// What a configuration holds fixed (the controller context of one configuration).
struct Robot {
  double cx, cy, at, bt, ops, coef;  // coef: (ops + 6.2)^2 - 9, its repulsion weight
  Xy target;
  bool assigned;
};

// Shared by every configuration of a call: the layout and the options.
struct Layout {
  int n, K;
  const int32_t* nbr;   // (n, K) neighbour slots in the original's order
  const int32_t* count;  // (n,) real slots of each robot (they come first)
  const double* centers;
  double l1, l2;
  int n_steps;
  bool symmetric_dead_band;
  double far_status2, far_touch2, far_apart2;  // (zone + l2 + slack)^2 of the mid-arm bound
};

// jnp.sign.
double sign(double x) { return x > 0 ? 1.0 : (x < 0 ? -1.0 : 0.0); }

// The sum of the last commanded rates, oldest first (XLA's order for jnp.sum over the window).
double sum_buffer(const double* buf, int head) {
  double s = 0.0;
  for (int r = 0; r < BUFFER; ++r) s += buf[(head + r) % BUFFER];
  return s;
}

// ---------------------------------------------------------------------------- slot geometry
bool lookup_bad(Xy e, Xy t, Xy oe, Xy ot) {
  // controller._lookup_bad: on the axis tip -> own target, (s2 >= 0) != (s4 >= |v|^2).
  const double vx = t.x - e.x, vy = t.y - e.y;
  const double s2 = (oe.x - e.x) * vx + (oe.y - e.y) * vy;
  const double s4 = (ot.x - e.x) * vx + (ot.y - e.y) * vy;
  return (s2 >= 0) != (s4 >= vx * vx + vy * vy);
}

bool opposite(Xy q, Xy p, Xy oe, Xy ot) {
  // controller._opposite: the other's tip and target on opposite sides along q -> p.
  const double vx = p.x - q.x, vy = p.y - q.y;
  const double p1 = (oe.x - q.x) * vx + (oe.y - q.y) * vy;
  const double p2 = (ot.x - q.x) * vx + (ot.y - q.y) * vy;
  return p1 * p2 < 0;
}

// Robot i against one neighbour slot j at step t (sequential.slot_geometry), each part
// computed on first use: the mid-arm distance always, the nine point distances where a zone
// can be reached, the deadlock test where a rule reads it.
class SlotGeometry {
 public:
  SlotGeometry(const Layout& lay, const Pose& me, const Pose& you, const Xy& my_target,
               const Xy& your_target, double mid2)
      : lay_(lay), me_(me), you_(you), mt_(my_target), yt_(your_target), mid2_(mid2) {}

  // Whether any two points can be closer than the zone whose bound is far2.
  bool near(double far2) const { return mid2_ < far2; }

  // j's elbow and mid-arm both within Z_ON of i's tip.
  bool touching() {
    if (!near(lay_.far_touch2)) return false;
    distances();
    return d2_[TIP][ELBOW] < Z_ON * Z_ON && d2_[TIP][MID] < Z_ON * Z_ON;
  }

  // Squared closest distance of i's points to j's tip or mid-arm (+inf where out of reach of
  // the status zone, which is all it is compared with).
  double zone2() {
    if (!near(lay_.far_status2)) return std::numeric_limits<double>::infinity();
    distances();
    double z = d2_[ELBOW][TIP];
    for (int p = 0; p < 3; ++p) z = std::min(z, std::min(d2_[p][TIP], d2_[p][MID]));
    return z;
  }

  // Closest parts more than STOP_DEADLOCK apart.
  bool apart() {
    if (!near(lay_.far_apart2)) return true;
    distances();
    return closest2() > STOP_DEADLOCK * STOP_DEADLOCK;
  }

  // The original's deadlock test with i as the agent (controller._deadlock_geometry, dead_a).
  bool dead() {
    if (dead_state_ < 0) dead_state_ = deadlock_test() ? 1 : 0;
    return dead_state_ == 1;
  }

  // (dx, dy, d^2) of i's point p and j's point q.
  double dx(int p, int q) { return distances(), dx_[p][q]; }
  double dy(int p, int q) { return distances(), dy_[p][q]; }
  double d2(int p, int q) { return distances(), d2_[p][q]; }

 private:
  void distances() {
    if (have_) return;
    have_ = true;
    for (int p = 0; p < 3; ++p)
      for (int q = 0; q < 3; ++q) {
        dx_[p][q] = me_.p[p].x - you_.p[q].x;
        dy_[p][q] = me_.p[p].y - you_.p[q].y;
        d2_[p][q] = dx_[p][q] * dx_[p][q] + dy_[p][q] * dy_[p][q];
      }
  }

  double closest2() const {
    double best = d2_[0][0];
    for (int p = 0; p < 3; ++p)
      for (int q = 0; q < 3; ++q) best = std::min(best, d2_[p][q]);
    return best;
  }

  bool deadlock_test() {
    distances();
    // running arg-min over the 9 point pairs from (elbow, elbow), first strictly smaller kept
    double best = d2_[0][0];
    int ia = 0, jn = 0;
    for (int p = 0; p < 3; ++p)
      for (int q = 0; q < 3; ++q)
        if (d2_[p][q] < best) best = d2_[p][q], ia = p, jn = q;
    const Xy qa = me_.p[ia], qn = you_.p[jn];
    const Xy ea = me_.p[TIP], en = you_.p[TIP];
    const bool a_end = ia == TIP, n_end = jn == TIP;
    if (a_end && n_end) return lookup_bad(ea, mt_, en, yt_);
    if (a_end) return lookup_bad(ea, mt_, en, yt_) || opposite(qn, qa, ea, mt_);
    if (n_end) return opposite(qa, qn, en, yt_) || lookup_bad(en, yt_, ea, mt_);
    return opposite(qa, qn, en, yt_) || opposite(qn, qa, ea, mt_);
  }

  const Layout& lay_;
  const Pose &me_, &you_;
  const Xy &mt_, &yt_;
  const double mid2_;
  bool have_ = false;
  int dead_state_ = -1;
  double dx_[3][3], dy_[3][3], d2_[3][3];
};

// ---------------------------------------------------------------------------- one configuration
class Run {
 public:
  Run(const Layout& lay) : lay_(lay), robot_(lay.n), pose_(lay.n), mid_(lay.n), flags_(lay.n),
        motion_(lay.n), turn_(lay.n), to_target_(lay.n), slow_old_(lay.n), slow_new_(lay.n),
        fresh_b_(lay.n) {}

  // The context of one configuration: targets (folded tip where unassigned) and their angles
  // (kinematics.inverse), dataset priorities.
  void context(const double* targets, const int32_t* priority, const int32_t* parity,
               const uint8_t* assigned) {
    const double l1 = lay_.l1, l2 = lay_.l2;
    for (int i = 0; i < lay_.n; ++i) {
      Robot& r = robot_[i];
      r.cx = lay_.centers[2 * i];
      r.cy = lay_.centers[2 * i + 1];
      r.assigned = assigned[i] != 0;
      r.target.x = r.assigned ? targets[2 * i] : r.cx + (l1 - l2);
      r.target.y = r.assigned ? targets[2 * i + 1] : r.cy + 0.0;
      const double dx = r.target.x - r.cx, dy = r.target.y - r.cy;
      const double r2 = dx * dx + dy * dy;
      const double cb = std::clamp((l1 * l1 + l2 * l2 - r2) / (2.0 * l1 * l2), -1.0, 1.0);
      const double b = (parity[i] >= 0 ? -1.0 : 1.0) * std::acos(cb);
      const double a = std::atan2(dy, dx) - std::atan2(-l2 * std::sin(b), l1 - l2 * cb);
      r.at = r.assigned ? wrap_angle(a) : 0.0;
      r.bt = r.assigned ? b : 0.0;
      r.ops = static_cast<double>(priority[i]);
      r.coef = (r.ops + CSTE_FORCE) * (r.ops + CSTE_FORCE) - D2_SQ;
    }
  }

  // All robots folded and at rest; every flag at the original's start (sequential.initial_state).
  void initial_state() {
    for (int i = 0; i < lay_.n; ++i) {
      motion_[i] = Motion{};
      motion_[i].conv_since = -1;
      flags_[i] = Flags{true, true, -1, 0, 0.0, robot_[i].ops, 0.0, 0.0};
    }
    head_ = 0;
    min_d2_ = std::numeric_limits<double>::infinity();
    far_min2_ = min_d2_;
    hits_ = 0;
  }

  // sequential.step, n_steps times.
  void simulate() {
    for (int t = 0; t < lay_.n_steps; ++t) {
      layer_pass(t);
      advance(t);
    }
  }

  // controller_result: the final pose's closest approach added, the LABEL_TOL criterion.
  void result(uint8_t* converged, double* angles, int32_t* steps, double* min_distance,
              int32_t* guard_hits) {
    points();
    for (int i = 0; i < lay_.n; ++i) closest_approach(i);
    for (int i = 0; i < lay_.n; ++i) {
      const Motion& m = motion_[i];
      const bool conv = std::abs(m.a - robot_[i].at) < LABEL_TOL &&
                        std::abs(m.b - robot_[i].bt) < LABEL_TOL;
      converged[i] = conv;
      angles[2 * i] = m.a;
      angles[2 * i + 1] = m.b;
      steps[i] = conv ? m.conv_since : -1;
    }
    *min_distance = std::sqrt(min_d2_);
    *guard_hits = hits_;
  }

 private:
  static double wrap_angle(double t) {
    // kinematics.wrap_angle with jnp.mod's sign rule: to (-pi, pi].
    double w = std::fmod(t + kPi, 2 * kPi);
    if (w != 0 && w < 0) w += 2 * kPi;
    w -= kPi;
    return w == -kPi ? kPi : w;
  }

  // sequential.points: elbow c + l1 e(a), mid-arm and tip of every robot.
  void points() {
    const double l1 = lay_.l1, l2 = lay_.l2;
    for (int i = 0; i < lay_.n; ++i) {
      const Motion& m = motion_[i];
      Pose& q = pose_[i];
      const double s = m.a + m.b + kPi;
      q.ca = std::cos(m.a), q.sa = std::sin(m.a), q.cs = std::cos(s), q.ss = std::sin(s);
      const double jx = robot_[i].cx + l1 * q.ca, jy = robot_[i].cy + l1 * q.sa;
      q.p[ELBOW] = {jx, jy};
      q.p[MID] = {jx + 0.5 * l2 * q.cs, jy + 0.5 * l2 * q.ss};
      q.p[TIP] = {jx + l2 * q.cs, jy + l2 * q.ss};
      mid_[i] = q.p[MID];
    }
  }

  // Robot i against its neighbour j, the mid-arm distance computed now.
  SlotGeometry slot(int i, int j) const {
    const double dx = mid_[i].x - mid_[j].x, dy = mid_[i].y - mid_[j].y;
    return SlotGeometry(lay_, pose_[i], pose_[j], robot_[i].target, robot_[j].target,
                        dx * dx + dy * dy);
  }

  // Stage 1 of a step (sequential.layer_pass): every robot's turn in layout order. A
  // neighbour's second-joint mean speed is read as it stands at i's turn: step t's for robots
  // before i, step t - 1's for the others.
  void layer_pass(int t) {
    points();
    for (int i = 0; i < lay_.n; ++i) {
      const Motion& m = motion_[i];
      const double ux = pose_[i].p[TIP].x - robot_[i].target.x;
      const double uy = pose_[i].p[TIP].y - robot_[i].target.y;
      to_target_[i] = std::sqrt(ux * ux + uy * uy);
      fresh_b_[i] = t >= MEAN_WINDOW + 1 ? sum_buffer(m.buf_b, head_) / MEAN_WINDOW : m.mean_b;
      slow_old_[i] = std::abs(m.mean_b) < STALL_SPEED;
      slow_new_[i] = std::abs(fresh_b_[i]) < STALL_SPEED;
    }
    for (int i = 0; i < lay_.n; ++i) turn(i, t);
  }

  // Robot i's turn: the visit of every neighbour slot in order, each followed by its
  // repulsion with the zone the visit chose (nothing later in the turn changes it), and the
  // release of i's yielders.
  void turn(int i, int t) {
    const int32_t* nbr = lay_.nbr + static_cast<int64_t>(i) * lay_.K;
    const Robot& ri = robot_[i];
    const double berr = std::abs(motion_[i].b - ri.bt);
    const Arrival arrival{ri.assigned && berr < ARRIVE_IN, ri.assigned && berr > ARRIVE_OUT};
    Flags& me = flags_[i];
    bool status = true, released = false;
    Turn& out = turn_[i];
    double sx[3] = {0, 0, 0}, sy[3] = {0, 0, 0};
    for (int k = 0; k < lay_.count[i]; ++k) {
      const int j = nbr[k];
      SlotGeometry g = slot(i, j);
      released |= visit(i, j, t, g, arrival, status);
      if (g.near(far_min2_)) closest_of(g);
      if (g.near(lay_.far_touch2)) repulsion(j, g, sx, sy);  // its zone is at most Z_ON
    }
    // advance reads i's flags as they are here, before the release reaches any robot
    out.attracted = me.attracted;
    out.pair = me.pair;
    out.pseudo = me.pseudo;
    out.rt_x = me.rt_x;
    out.rt_y = me.rt_y;
    out.fx = ((0.0 + sx[0]) + sx[1]) + sx[2];
    out.fy = ((0.0 + sy[0]) + sy[1]) + sy[2];
    if (released) release_yielders(i);
  }

  // Robot i's visit of its neighbour j, in the order of the original loop's body; returns
  // whether i stopped yielding to j (sequential._visit). The rules between two robots act
  // only where both are assigned; each tests i's own flags first, so that a visit that can
  // change nothing reads nothing of j.
  bool visit(int i, int j, int t, SlotGeometry& g, const Arrival& arrival, bool& status) {
    Flags& me = flags_[i];
    if (robot_[i].assigned) {
      new_deadlock(i, j, t, g);
      end_deadlock(i, j, g);
      const bool winner = me.pseudo > robot_[i].ops;
      if (status_change(i, j, g, status)) release_partner(i, winner);
    }
    arrived(me, arrival);
    const bool free = status && me.yield_to == j;
    if (free) freed(me);
    return free;
  }

  // localize_deadlock (sequential._new_deadlock): equal priorities, both attracted, in no
  // pair, i not arrived, from step 11; slow (both second-joint means below 0.08 rad/s) or
  // touching; and the geometric test says deadlock. The one farther from its target (ties: i)
  // wins: pseudo-priority + 1, and the loser's repulsive target is the winner's target.
  void new_deadlock(int i, int j, int t, SlotGeometry& g) {
    Flags& me = flags_[i];
    if (!(t > DEADLOCK_FROM_STEP && me.moving && me.attracted && me.pair == 0)) return;
    const bool slow = slow_old_[i] && (j < i ? slow_new_[j] : slow_old_[j]);
    if (!(slow || g.touching())) return;
    Flags& you = flags_[j];
    const Robot &ri = robot_[i], &rj = robot_[j];
    if (!(rj.assigned && you.attracted && ri.ops == rj.ops && you.pair == 0 && g.dead())) return;
    me.pair = you.pair = i + 1;
    if (!(to_target_[i] < to_target_[j])) {
      me.pseudo = ri.ops + 1.0;
      you.rt_x = ri.target.x, you.rt_y = ri.target.y;
    } else {
      you.pseudo = rj.ops + 1.0;
      me.rt_x = rj.target.x, me.rt_y = rj.target.y;
    }
  }

  // Stopping criteria seen from i when it is the winner of the pair it shares with j
  // (sequential._end_deadlock): the pair ends when the test no longer says deadlock, both
  // arrived, or they are apart; a j that yielded to i is attracted again, memory kept.
  void end_deadlock(int i, int j, SlotGeometry& g) {
    Flags& me = flags_[i];
    if (!(me.pseudo > robot_[i].ops)) return;
    Flags& you = flags_[j];
    if (!(robot_[j].assigned && me.pair == you.pair)) return;
    if (!((!me.moving && !you.moving) || g.apart() || !g.dead())) return;
    me.pair = 0, me.pseudo = robot_[i].ops, me.rt_x = 0.0, me.rt_y = 0.0;
    if (you.yield_to == i && !you.attracted) you.attracted = true;
    you.pair = 0, you.rt_x = 0.0, you.rt_y = 0.0;
  }

  // agent_status_change of i against j (sequential._status_change), the original's 16 cases
  // in closed form; called when a point of i is in j's zone (6.8 mm, 7.8 mm while i yields).
  // j counts when it is not arrived or yields itself. When j's number beats i's, i yields to j
  // and remembers j's number; i in a pair that j is not in also leaves its pair. Sets the
  // carried status flag (False: j holds i); returns whether i left its pair.
  bool status_change(int i, int j, SlotGeometry& g, bool& status) {
    Flags &me = flags_[i], &you = flags_[j];
    const double zone = me.attracted ? STATUS_ZONE : STATUS_ZONE + STATUS_MARGIN;
    if (!(robot_[j].assigned && g.zone2() < zone * zone)) return false;
    const double ops = robot_[i].ops, ops_n = robot_[j].ops;
    const bool gate = you.moving || !you.attracted;
    const bool both = me.pair > 0 && you.pair > 0, mine_only = me.pair > 0 && you.pair == 0;
    const double yours_live = you.attracted ? you.pseudo : you.mem_pr;
    const double mine = both ? (me.attracted ? me.pseudo : me.mem_pr)
                             : ((mine_only || me.attracted) ? ops : me.mem_pr);
    const double yours = both ? yours_live : ((you.pair > 0 || you.attracted) ? ops_n : you.mem_pr);
    const double attracted_number = me.attracted ? you.pseudo : ops_n;
    const double remember =
        both ? yours_live
             : (you.pair > 0 ? ops_n : (you.attracted ? attracted_number : you.mem_pr));
    const bool press = gate && mine < yours;
    const bool leave = press && mine_only;
    if (press) me.attracted = false, me.yield_to = j, me.mem_pr = remember;
    if (leave) me.pair = 0, me.pseudo = ops;
    status = !(gate && (press || me.yield_to == j));
    return leave;
  }

  // reset_status_FromDeadlockSituationToNone (sequential._release_partner): the first
  // neighbour (visit order) in a pair leaves it, whoever it is paired with; a loser leaving
  // also resets that neighbour's pseudo-priority.
  void release_partner(int i, bool winner) {
    const int32_t* nbr = lay_.nbr + static_cast<int64_t>(i) * lay_.K;
    for (int k = 0; k < lay_.count[i]; ++k) {
      Flags& f = flags_[nbr[k]];
      if (f.pair > 0) {
        f.pair = 0;
        if (!winner) f.pseudo = robot_[nbr[k]].ops;
        return;
      }
    }
  }

  // Arrived, re-evaluated at every visit: below ARRIVE_IN, out again above ARRIVE_OUT while
  // attracted (the original's hysteresis); an unassigned robot never arrives.
  static void arrived(Flags& me, const Arrival& arrival) {
    if (arrival.in)
      me.moving = false;
    else if (arrival.out && me.attracted)
      me.moving = true;
  }

  static void freed(Flags& f) {
    f.attracted = true;
    f.yield_to = -1;
    f.mem_pr = 0.0;
  }

  // The release (sequential._release_yielders and _chain): the first neighbour yielding to i
  // is attracted again, then at each deeper level the first neighbour yielding to the last
  // released robot, to CHAIN_DEPTH_SEQ levels in all.
  void release_yielders(int i) {
    int cur = i;
    for (int level = 0; level < CHAIN_DEPTH_SEQ && cur >= 0; ++level) {
      const int32_t* nbr = lay_.nbr + static_cast<int64_t>(cur) * lay_.K;
      int next = -1;
      for (int k = 0; k < lay_.count[cur]; ++k) {
        Flags& f = flags_[nbr[k]];
        if (f.yield_to == cur && !f.attracted) {
          freed(f);
          next = nbr[k];
          break;
        }
      }
      cur = next;
    }
  }

  // The repulsion on robot i from its neighbour j (sequential._repulsion): w = coef / (d^2 -
  // 1)^2 on the pairs (tip, tip), (tip, mid), (mid, mid) closer than the zone the visit chose
  // (3.5 mm from an arrived, attracted neighbour, else 7.5 mm), and the guard's clamps; summed
  // per pair into sx, sy.
  void repulsion(int j, SlotGeometry& g, double* sx, double* sy) {
    static constexpr int kPairs[3][2] = {{TIP, TIP}, {TIP, MID}, {MID, MID}};
    const bool zone_off = !flags_[j].moving && flags_[j].attracted;
    const double zone2 = zone_off ? Z_OFF * Z_OFF : Z_ON * Z_ON;
    for (int r = 0; r < 3; ++r) {
      const int p = kPairs[r][0], q = kPairs[r][1];
      const double dd = g.d2(p, q);
      if (!(dd < zone2)) continue;
      const double gap = dd - 1.0;
      hits_ += gap < GUARD_FLOOR;
      const double floor = std::max(gap, GUARD_FLOOR);
      const double w = robot_[j].coef / (floor * floor);
      sx[r] += w * g.dx(p, q);
      sy[r] += w * g.dy(p, q);
    }
  }

  // The closest approach of i's and j's tips and mid-arms into the running minimum.
  void closest_of(SlotGeometry& g) {
    const double d = std::min(std::min(g.d2(TIP, TIP), g.d2(TIP, MID)),
                              std::min(g.d2(MID, MID), g.d2(MID, TIP)));
    if (d < min_d2_) {
      min_d2_ = d;
      const double reach = std::sqrt(d) + lay_.l2 + BOUND_SLACK;
      far_min2_ = reach * reach;
    }
  }

  // The closest approach of robot i to its neighbours in the current pose.
  void closest_approach(int i) {
    const int32_t* nbr = lay_.nbr + static_cast<int64_t>(i) * lay_.K;
    for (int k = 0; k < lay_.count[i]; ++k) {
      SlotGeometry g = slot(i, nbr[k]);
      if (g.near(far_min2_)) closest_of(g);
    }
  }

  // controller.shape_rate: reversal -> 0; growth above x1.2 -> 1.2 prev, a drop of more than
  // 40 % (from |prev| >= vmin) -> 0.8 prev; from rest (and at step 0) +-vmin; saturation at
  // vmax; the dead band.
  double shape_rate(double v, double prev, double vmin, double vmax, int t) const {
    if ((prev < 0 && v > 0) || (prev > 0 && v < 0)) v = 0.0;
    const bool big = std::abs(prev) >= vmin;
    const double sp = big ? prev : 1.0;
    const bool up = big && std::abs(v) > std::abs(prev) && (v - prev) / sp > 0.2;
    const bool down = big && std::abs(v) > vmin / 2 && std::abs(v) < std::abs(prev) &&
                      (prev - v) / sp > 0.4;
    v = up ? 1.2 * prev : (down ? 0.8 * prev : v);
    if (prev == 0) v = sign(v) * vmin;
    if (t == 0) v = sign(v) * vmin;
    v = std::clamp(v, -vmax, vmax);
    const bool pos0 = v >= 0 && v < vmin / 2, posm = v > vmin / 2 && v <= vmin;
    if (lay_.symmetric_dead_band) {
      const bool neg0 = v <= 0 && v > -vmin / 2, negm = v < -vmin / 2 && v >= -vmin;
      return (pos0 || neg0) ? 0.0 : (posm ? vmin : (negm ? -vmin : v));
    }
    const bool neg0 = v > -vmin && v <= 0;
    return (pos0 || neg0) ? 0.0 : (posm ? vmin : v);
  }

  // Stage 2 (sequential.advance): rates from the turns' flags (attraction, repulsion through
  // the tip Jacobian, the loser's push away from the winner's target, anti-stall), shaping,
  // and the move to step t + 1 with the speed memories.
  void advance(int t) {
    for (int i = 0; i < lay_.n; ++i) {
      const Robot& r = robot_[i];
      const Turn& tr = turn_[i];
      const Pose& q = pose_[i];
      Motion& m = motion_[i];
      const bool loser = tr.pair > 0 && tr.pseudo == r.ops;
      double va, vb;
      attraction(r, tr, m, loser, va, vb);
      const double jac[4] = {-lay_.l1 * q.sa - lay_.l2 * q.ss, lay_.l1 * q.ca + lay_.l2 * q.cs,
                             -lay_.l2 * q.ss, lay_.l2 * q.cs};  // J_a (x, y), J_b (x, y)
      va = va + K_REP * (tr.fx * jac[0] + tr.fy * jac[1]);
      vb = vb + K_REP * (tr.fx * jac[2] + tr.fy * jac[3]);
      if (loser) away_from_winner(tr, q, jac, va, vb);
      anti_stall(m, va, vb, std::abs(m.b - r.bt) > STALL_FAR);
      va = r.assigned ? shape_rate(va, m.va, VMIN_A, VMAX_A, t) : 0.0;
      vb = r.assigned ? shape_rate(vb, m.vb, VMIN_B, VMAX_B, t) : 0.0;
      move(r, m, va, vb, fresh_b_[i], t);
    }
    head_ = (head_ + 1) % BUFFER;
  }

  // sequential._attraction: -0.2 sign(q - q*) (p + 1.8) / 2 per joint outside its tolerance,
  // off while yielding and for the loser of a pair.
  static void attraction(const Robot& r, const Turn& tr, const Motion& m, bool loser, double& va,
                         double& vb) {
    const double size = K_ATTR * (tr.pseudo + CONST_ATTRACTIVE) / 2;
    const bool on = tr.attracted && !loser && r.assigned;
    const double ea = m.a - r.at, eb = m.b - r.bt;
    va = on && std::abs(ea) > ATTR_TOL_A ? -sign(ea) * size : 0.0;
    vb = on && std::abs(eb) > ATTR_TOL_B ? -sign(eb) * size : 0.0;
  }

  // sequential._away_from_winner: the loser's push -((v_max + v_min) / 2.4) J^T unit(r - tip),
  // r its repulsive target (the winner's target).
  static void away_from_winner(const Turn& tr, const Pose& q, const double* jac, double& va,
                               double& vb) {
    const double ka = (VMAX_A + VMIN_A) / REPULSIVE_TARGET_FACTOR;
    const double kb = (VMAX_B + VMIN_B) / REPULSIVE_TARGET_FACTOR;
    double ux = tr.rt_x - q.p[TIP].x, uy = tr.rt_y - q.p[TIP].y;
    const double norm = std::sqrt(ux * ux + uy * uy);
    ux = ux / norm, uy = uy / norm;
    va = va + -ka * (ux * jac[0] + uy * jac[1]);
    vb = vb + -kb * (ux * jac[2] + uy * jac[3]);
  }

  // The move to step t + 1: integration without clamping, the window of commanded rates and
  // its "6-step mean" (from step 7), and the steps since which the robot stays converged.
  void move(const Robot& r, Motion& m, double va, double vb, double fresh_b, int t) const {
    m.a = m.a + DT * va, m.b = m.b + DT * vb;
    m.va = va, m.vb = vb;
    if (t >= MEAN_WINDOW + 1) {
      m.mean_a = sum_buffer(m.buf_a, head_) / MEAN_WINDOW;
      m.mean_b = fresh_b;
    }
    m.buf_a[head_] = va, m.buf_b[head_] = vb;  // the oldest entry becomes the newest
    const bool crit = std::abs(m.a - r.at) < LABEL_TOL && std::abs(m.b - r.bt) < LABEL_TOL;
    m.conv_since = crit ? (m.conv_since < 0 ? t + 1 : m.conv_since) : -1;
  }

  // Reading 5: below 0.08 rad/s mean speed the remembered offset is added, above it the
  // offset is refreshed to mean + 0.08 sign(mean); only while the second joint is far.
  static void anti_stall(Motion& m, double& va, double& vb, bool far) {
    if (!far) return;
    if (std::abs(m.mean_a) < STALL_SPEED)
      va = va + m.add_a;
    else
      m.add_a = m.mean_a + sign(m.mean_a) * STALL_SPEED;
    if (std::abs(m.mean_b) < STALL_SPEED)
      vb = vb + m.add_b;
    else
      m.add_b = m.mean_b + sign(m.mean_b) * STALL_SPEED;
  }

  const Layout& lay_;
  std::vector<Robot> robot_;
  std::vector<Pose> pose_;
  std::vector<Xy> mid_;  // the mid-arm points again, packed for the slots' first test
  std::vector<Flags> flags_;
  std::vector<Motion> motion_;
  std::vector<Turn> turn_;
  std::vector<double> to_target_;
  std::vector<char> slow_old_, slow_new_;
  std::vector<double> fresh_b_;
  int head_ = 0;
  double min_d2_ = 0, far_min2_ = 0;  // running closest approach, and its mid-arm bound
  int32_t hits_ = 0;
};

double far2(double zone, double l2) {
  const double reach = zone + l2 + BOUND_SLACK;
  return reach * reach;
}

}  // namespace

// Simulates B configurations of one layout; configuration b's inputs start at b * n (targets
// and angles at 2 b n). Returns 0.
extern "C" int jaxknn_sequential_f64(
    int B, int n, int K, const int32_t* nbr, const int32_t* count, const double* centers,
    const double* targets, const int32_t* priority, const int32_t* parity,
    const uint8_t* assigned, double l1, double l2, int n_steps, int symmetric_dead_band,
    int threads, uint8_t* converged, double* final_angles, int32_t* steps_to_converge,
    double* min_distance, int32_t* guard_hits) {
  Layout lay{n, K, nbr, count, centers, l1, l2, n_steps, symmetric_dead_band != 0,
             far2(STATUS_ZONE + STATUS_MARGIN, l2), far2(Z_ON, l2), far2(STOP_DEADLOCK, l2)};
  std::atomic<int> next{0};
  auto work = [&]() {
    Run run(lay);
    for (int b = next++; b < B; b = next++) {
      const int64_t o = static_cast<int64_t>(b) * n;
      run.context(targets + 2 * o, priority + o, parity + o, assigned + o);
      run.initial_state();
      run.simulate();
      run.result(converged + o, final_angles + 2 * o, steps_to_converge + o, min_distance + b,
                 guard_hits + b);
    }
  };
  const int workers = std::max(1, std::min(threads, B));
  std::vector<std::thread> pool;
  for (int w = 1; w < workers; ++w) pool.emplace_back(work);
  work();
  for (std::thread& thread : pool) thread.join();
  return 0;
}
