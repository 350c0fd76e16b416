#define _GNU_SOURCE /* sem_clockwait */
/* The force node's real-time I/O: take PlatformState and publish WinchSetpoint and the
 * effort Float64MultiArray straight on the rcl handles rclpy created, with C messages
 * allocated once. It skips what rclpy does per message in Python (building and
 * converting message objects: ~36 us per take, ~25 us per publish on top of the DDS
 * write here), not what rcl and the middleware do. Loaded with ctypes by
 * cdpr_ros_common/rt_io.py; held equal to the rclpy path by test/test_rt_io.py.
 *
 * Publishing can go through a publisher thread, as realtime_tools' RealtimePublisher does
 * for ros2_controllers: the loop copies the setpoint into a ring slot and posts; the thread
 * runs rcl_publish (the DDS write, ~25 us per message here) off the loop's path. The ring
 * keeps every setpoint in order while the thread is at most CDPR_IO_RING cycles behind;
 * beyond that the newest are dropped and counted (never the loop waits).
 *
 * One control loop thread owns a cdpr_io_t (take, publish); the publisher thread only
 * reads the slots the loop has released.
 */
#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <sched.h>
#include <semaphore.h>
#include <stdatomic.h>
#include <time.h>
#include <stdio.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "cdpr_msgs/msg/platform_state.h"
#include "cdpr_msgs/msg/pose_estimate.h"
#include "cdpr_msgs/msg/winch_setpoint.h"
#include "rcl/error_handling.h"
#include "rcl/publisher.h"
#include "rcl/subscription.h"
#include "rcutils/error_handling.h"
#include "rosidl_runtime_c/primitives_sequence_functions.h"
#include "rosidl_runtime_c/string_functions.h"
#include "sensor_msgs/msg/joint_state.h"
#include "std_msgs/msg/float64_multi_array.h"
#include "std_msgs/msg/multi_array_dimension.h"

#define CDPR_IO_MAX_CABLES 64
#define CDPR_IO_MAX_POSE 6
/* Setpoints in flight to the publisher thread: 0.5 s at 2 kHz. A Fast DDS write here
 * blocked for 333 ms once while a new participant (the sim) was being matched. */
#define CDPR_IO_RING 1024
#define CDPR_IO_NAME 32
#define CDPR_IO_FRAME 256 /* expected and reported header.frame_id, NUL included */
#define CDPR_IO_JOINT 128 /* a winch joint name, NUL included */
#define CDPR_IO_NAMES 1024 /* the names of a rejected JointState, '\n'-joined (cut) */
/* PoseEstimates in flight to the publisher thread (one per joint state: 128 ms at 1 kHz) */
#define CDPR_IO_POSE_RING 128
#define CDPR_IO_STATUS 128 /* PoseEstimate.status, NUL included (cut) */

/* Codes of cdpr_state_t.error: why the last rejected state was rejected. */
enum {
  CDPR_IO_STATE_OK = 0,
  CDPR_IO_STATE_WRONG_ROBOT = 1, /* dof or number of cables differ from the robot's */
  CDPR_IO_STATE_SHORT_RPY = 2,   /* rpy / rpy_rate too short for the dof */
  CDPR_IO_STATE_BAD_RPY = 3,     /* rpy / rpy_rate have the wrong length */
  CDPR_IO_STATE_NOT_FINITE = 4,  /* NaN or Inf in the pose or its rate */
  CDPR_IO_STATE_WRONG_FRAME = 5, /* header.frame_id is not the expected one */
};

static int64_t wall_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_REALTIME, &t);
  return (int64_t)t.tv_sec * 1000000000 + t.tv_nsec;
}

/* The latest valid state in the robot's pose coordinates: the C twin of
 * node.pose_from_state plus the fields the loop keeps (cdpr_ros_common/rt_io.py). */
typedef struct {
  double x[CDPR_IO_MAX_POSE];  /* pose coordinates [m, rad] */
  double xd[CDPR_IO_MAX_POSE]; /* their rates [m/s, rad/s] */
  int64_t source_ns;           /* DDS source timestamp [ns since epoch] */
  int64_t received_ns;         /* DDS receive timestamp [ns since epoch] */
  int32_t stamp_sec;           /* header.stamp */
  uint32_t stamp_nanosec;
  int32_t n_intact;            /* entries of intact (0: the sim sent none) */
  uint8_t intact[CDPR_IO_MAX_CABLES];
  int32_t taken;    /* states taken by the last call */
  int32_t rejected; /* of those, rejected (error says why for the last one) */
  int32_t error;
  int32_t error_dof; /* dof and cable count of the last rejected state */
  int32_t error_cables;
  /* Freshness by content (set by the caller, kept across calls): a state is kept only if
   * its stamp is not older than the kept one's (older: counted in `older`, and in `stale`
   * when more than max_lag_ns older), and, when max_source_age_ns > 0, only if it left its
   * publisher (DDS source timestamp) at most that long before this take (`stale`). */
  int64_t max_lag_ns;
  int64_t max_source_age_ns;
  int64_t newest_ns; /* stamp of the kept state [ns]; INT64_MIN: accept any stamp */
  int32_t older;     /* taken states older than the kept one, by the last call */
  int32_t stale;     /* of those or of the rest: beyond max_lag_ns or max_source_age_ns */
  int32_t kept;      /* taken states that became the kept one, by the last call */
  /* Stamp hygiene, counted (not dropped) for every taken state in the expected frame:
   * stamped more than max_ahead_ns after this host's wall clock at the take (set by the
   * caller; 0: not counted), or stamped 0 (unset). */
  int64_t max_ahead_ns;
  int32_t ahead; /* by the last call */
  int32_t zero;  /* by the last call */
  int32_t wrong_frame; /* rejected for their frame_id (also in `rejected`), by the last call */
  char error_frame[CDPR_IO_FRAME]; /* frame_id of the last one rejected for it (cut) */
} cdpr_state_t;

/* One setpoint as the loop hands it over; the arrays have m (forces, active) or
 * n (wrenches) entries. */
typedef struct {
  const double *forces;   /* [N] */
  const uint8_t *active;  /* 0/1 per cable */
  const double *desired;  /* w [N, N m] */
  const double *achieved; /* -A^T f [N, N m] */
  const char *method_name;
  int64_t stamp_ns;        /* header.stamp [ns since epoch] */
  int64_t state_source_ns; /* [ns since epoch] */
  double residual_norm;
  double compute_time; /* [s] */
  uint64_t cycle;
  int32_t state_sec;
  uint32_t state_nanosec;
  uint32_t generation;
  uint8_t method;
  uint8_t wrench_met;
  const double *effort; /* m joint efforts of the effort array (NULL: the forces [N]) */
} cdpr_setpoint_t;

/* The newest valid setpoint taken by the simulator (cdpr_sim_node: its _on_setpoint). */
typedef struct {
  double forces[CDPR_IO_MAX_CABLES]; /* [N] */
  int64_t state_stamp_ns;            /* the state it answers [ns since epoch] */
  int64_t min_stamp_ns; /* set by the caller: answers to states stamped before this are stale */
  int32_t taken, rejected;
  int32_t older; /* valid ones computed from an older state than the kept one's (not kept) */
  int32_t stale; /* valid ones answering a state stamped before min_stamp_ns (not kept) */
  int32_t error;      /* CDPR_IO_COMMAND_*: why the last rejected one was rejected */
  int32_t error_size; /* its number of forces */
  uint8_t method;
  uint8_t negative; /* the kept one has forces < 0 (applied as 0 N) */
} cdpr_command_t;

enum { CDPR_IO_COMMAND_SIZE = 1, CDPR_IO_COMMAND_NOT_FINITE = 2 };

/* The newest valid effort array taken by the simulator (cell interface: a forward command
 * controller's input, cdpr_sim_node: its _on_efforts). Arrays carry no stamp: the last
 * valid one to arrive wins. */
typedef struct {
  double effort[CDPR_IO_MAX_CABLES]; /* in the joints' effort unit */
  int32_t taken, rejected, kept;
  int32_t error;      /* CDPR_IO_COMMAND_*: why the last rejected one was rejected */
  int32_t error_size; /* its number of entries */
  double error_value[CDPR_IO_MAX_CABLES]; /* its first entries (a NaN/Inf one: all m) */
} cdpr_efforts_t;

/* Codes of cdpr_joints_t.error (the reasons of cell_estimator.JointMap.decode). */
enum {
  CDPR_IO_JOINT_OK = 0,
  CDPR_IO_JOINT_NAMES = 1,      /* unknown, missing or repeated joint names */
  CDPR_IO_JOINT_SIZES = 2,      /* position/velocity/effort sizes differ from the names' */
  CDPR_IO_JOINT_NOT_FINITE = 3, /* NaN or Inf in a winch joint's values */
  CDPR_IO_JOINT_BOUNDS = 4,     /* beyond the plausibility bounds (JointMap._raw_bound) */
};

/* One JointState taken by the force node (state_source joint_states), its winch joints
 * in cable order and in cable units: rho = l_0 + g q [m], rho_dot = g q_dot [m/s],
 * f = k_f e [N] (cell_estimator.WinchArrays). */
typedef struct {
  double rho[CDPR_IO_MAX_CABLES];
  double rate[CDPR_IO_MAX_CABLES];
  double tension[CDPR_IO_MAX_CABLES];
  int64_t stamp_ns;    /* header.stamp [ns since epoch] */
  int64_t source_ns;   /* DDS source timestamp [ns since epoch] */
  int64_t received_ns; /* DDS receive timestamp [ns since epoch] */
  int32_t stamp_sec;
  uint32_t stamp_nanosec;
  int32_t taken; /* 1: a message was taken by the last call (valid when error is 0) */
  int32_t error; /* CDPR_IO_JOINT_* */
  int32_t n_names, n_position, n_velocity, n_effort; /* sizes of a rejected message */
  char names[CDPR_IO_NAMES];                         /* its names (NAMES only) */
} cdpr_joints_t;

/* One PoseEstimate as the loop hands it over (cdpr_force_node.node._publish_pose). */
typedef struct {
  const double *pose;     /* pose_size [m, rad] */
  const double *velocity; /* pose_size [m/s, rad/s] */
  const uint8_t *used;    /* m */
  const double *tension;  /* m [N] */
  const char *status;
  int32_t stamp_sec;
  uint32_t stamp_nanosec;
  double residual_norm; /* [m]; -1: not finite */
  double condition;     /* [-]; -1: not finite */
  uint16_t iterations;
  uint8_t converged;
  uint8_t cold_start;
} cdpr_pose_t;

typedef struct {
  double pose[CDPR_IO_MAX_POSE], velocity[CDPR_IO_MAX_POSE];
  double tension[CDPR_IO_MAX_CABLES];
  uint8_t used[CDPR_IO_MAX_CABLES];
  char status[CDPR_IO_STATUS];
  cdpr_pose_t head; /* its pointers point into this slot */
  const rcl_publisher_t *pub;
} pose_slot_t;

/* A platform state as the simulator computed it (cdpr_sim_node.node.fill_state_msg). */
typedef struct {
  double r[3], q[4], v[3], omega[3], a[3], omega_dot[3]; /* SI, quaternion (x, y, z, w) */
  double rpy[3], rpy_rate[3];                              /* [rad], [rad/s] */
  const uint8_t *intact;                                   /* m */
  const double *applied;                                   /* m [N] */
  int64_t stamp_ns;
  uint64_t step;
  double command_age; /* [s]; -1: none applied */
  uint8_t drive_state;
} cdpr_platform_t;

/* A setpoint copied out of the loop's buffers, waiting for the publisher thread. */
typedef struct {
  double forces[CDPR_IO_MAX_CABLES];
  double effort[CDPR_IO_MAX_CABLES];
  uint8_t active[CDPR_IO_MAX_CABLES];
  double desired[CDPR_IO_MAX_POSE], achieved[CDPR_IO_MAX_POSE];
  char method_name[CDPR_IO_NAME];
  cdpr_setpoint_t head; /* the scalars; its pointers point into this slot */
  const rcl_publisher_t *setpoint_pub, *effort_pub;
} slot_t;

typedef struct {
  cdpr_msgs__msg__PlatformState state;     /* taken (force node) */
  cdpr_msgs__msg__PlatformState state_out; /* published (simulator) */
  cdpr_msgs__msg__WinchSetpoint setpoint;  /* published (force node) */
  cdpr_msgs__msg__WinchSetpoint command;   /* taken (simulator) */
  std_msgs__msg__Float64MultiArray effort;
  sensor_msgs__msg__JointState joints;   /* taken (force node, joint_states) */
  sensor_msgs__msg__JointState joints_out;    /* published (simulator, cell interface) */
  std_msgs__msg__Float64MultiArray effort_in; /* taken (simulator, cell interface) */
  cdpr_msgs__msg__PoseEstimate pose_out; /* published (force node, joint_states) */
  int32_t dof, pose_size, m, n;
  /* the winch joints (cdpr_io_set_joints): names, per-cable maps and bounds, and the
   * message order of the last name list seen (cached: the same list every message) */
  int32_t joints_set;
  char joint_names[CDPR_IO_MAX_CABLES][CDPR_IO_JOINT];
  double joint_gain[CDPR_IO_MAX_CABLES], joint_l0[CDPR_IO_MAX_CABLES];
  double joint_tension_gain[CDPR_IO_MAX_CABLES], joint_bound[3][CDPR_IO_MAX_CABLES];
  int32_t cached_k; /* names of the cached list (0: none) */
  char cached_names[CDPR_IO_MAX_CABLES][CDPR_IO_JOINT];
  int32_t perm[CDPR_IO_MAX_CABLES]; /* message entry perm[i] is cable i */
  char error[1024]; /* the rcl error of the last failed call */
  /* publisher thread */
  int threaded;
  pthread_t thread;
  sem_t ready;
  atomic_int stop;
  atomic_int thread_error; /* rcl code of a failed publish in the thread (0: none) */
  atomic_ullong head, tail;  /* slots written by the loop / published by the thread */
  atomic_ullong dropped;
  atomic_llong max_publish_ns; /* longest rcl_publish pair since the last read */
  /* Messages of the watched subscription reported by its callback and taken: their
   * difference is what waits untaken (cdpr_io_spin_until), whatever the order of a take
   * and its message's callback (take_counted). */
  atomic_llong arrived_total, taken_total;
  slot_t ring[CDPR_IO_RING];
  atomic_ullong pose_head, pose_tail, pose_dropped;
  pose_slot_t pose_ring[CDPR_IO_POSE_RING];
  /* state arrivals, posted by the middleware's listener thread (a semaphore: no lock
   * that a preempted listener could hold while the loop waits for it) */
  sem_t arrival;
  int arrival_ready;
  const rcl_subscription_t *watched;
  int64_t woke_ns; /* CLOCK_MONOTONIC when the last wait returned (before the GIL) */
  int32_t check_frame;              /* taken states must carry expected_frame */
  char expected_frame[CDPR_IO_FRAME];
} cdpr_io_t;

static int32_t publish_now(cdpr_io_t *io, const rcl_publisher_t *setpoint_pub,
                           const rcl_publisher_t *effort_pub, const cdpr_setpoint_t *in);
static int32_t publish_pose_now(cdpr_io_t *io, const rcl_publisher_t *pub,
                                const cdpr_pose_t *in);

static int64_t now_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (int64_t)t.tv_sec * 1000000000 + t.tv_nsec;
}

static void *publisher_main(void *arg) {
  cdpr_io_t *io = arg;
  pthread_setname_np(pthread_self(), "cdpr_rt_publish"); /* top -H, ftrace */
  for (;;) {
    while (sem_wait(&io->ready) != 0 && errno == EINTR) {
    }
    unsigned long long tail = atomic_load_explicit(&io->tail, memory_order_relaxed);
    unsigned long long head = atomic_load_explicit(&io->head, memory_order_acquire);
    if (tail == head) { /* one post per item: a wake with no setpoint is for a pose */
      unsigned long long pt = atomic_load_explicit(&io->pose_tail, memory_order_relaxed);
      if (pt != atomic_load_explicit(&io->pose_head, memory_order_acquire)) {
        pose_slot_t *p = &io->pose_ring[pt % CDPR_IO_POSE_RING];
        int32_t ret = publish_pose_now(io, p->pub, &p->head);
        if (ret != 0 && atomic_load(&io->thread_error) == 0) atomic_store(&io->thread_error, ret);
        atomic_store_explicit(&io->pose_tail, pt + 1, memory_order_release);
        continue;
      }
      if (atomic_load(&io->stop)) return NULL;
      continue;
    }
    slot_t *s = &io->ring[tail % CDPR_IO_RING];
    const int64_t t0 = now_ns();
    int32_t ret = publish_now(io, s->setpoint_pub, s->effort_pub, &s->head);
    const int64_t took = now_ns() - t0;
    if (took > atomic_load(&io->max_publish_ns)) atomic_store(&io->max_publish_ns, took);
    if (ret != 0 && atomic_load(&io->thread_error) == 0) atomic_store(&io->thread_error, ret);
    atomic_store_explicit(&io->tail, tail + 1, memory_order_release);
  }
}

void cdpr_io_destroy(cdpr_io_t *io);

/* Messages for a robot with `dof` (2, 3, 6), pose_size coordinates, m cables and a
 * wrench of n entries; with `threaded`, a publisher thread (SCHED_FIFO `fifo_priority`
 * when > 0 and allowed). NULL when the sizes are out of range or memory is short. */
cdpr_io_t *cdpr_io_create(int32_t dof, int32_t pose_size, int32_t m, int32_t n,
                          int32_t threaded, int32_t fifo_priority) {
  if (pose_size < 1 || pose_size > CDPR_IO_MAX_POSE || m < 1 || m > CDPR_IO_MAX_CABLES ||
      n < 1 || n > CDPR_IO_MAX_POSE)
    return NULL;
  cdpr_io_t *io = calloc(1, sizeof *io);
  if (!io) return NULL;
  io->dof = dof, io->pose_size = pose_size, io->m = m, io->n = n;
  std_msgs__msg__Float64MultiArray *e = &io->effort;
  cdpr_msgs__msg__WinchSetpoint *s = &io->setpoint;
  /* The sequences keep their sizes: publishing never allocates. */
  cdpr_msgs__msg__PlatformState *so = &io->state_out;
  int ok = cdpr_msgs__msg__PlatformState__init(&io->state) &&
           cdpr_msgs__msg__PlatformState__init(so) &&
           cdpr_msgs__msg__WinchSetpoint__init(&io->command) &&
           cdpr_msgs__msg__WinchSetpoint__init(s) && std_msgs__msg__Float64MultiArray__init(e) &&
           rosidl_runtime_c__double__Sequence__init(&so->rpy, 3) &&
           rosidl_runtime_c__double__Sequence__init(&so->rpy_rate, 3) &&
           rosidl_runtime_c__boolean__Sequence__init(&so->cable_intact, (size_t)m) &&
           rosidl_runtime_c__double__Sequence__init(&so->applied_forces, (size_t)m) &&
           rosidl_runtime_c__String__assign(&s->header.frame_id, "base") &&
           rosidl_runtime_c__double__Sequence__init(&s->forces, (size_t)m) &&
           rosidl_runtime_c__boolean__Sequence__init(&s->cable_active, (size_t)m) &&
           rosidl_runtime_c__double__Sequence__init(&s->desired_wrench, (size_t)n) &&
           rosidl_runtime_c__double__Sequence__init(&s->achieved_wrench, (size_t)n) &&
           std_msgs__msg__MultiArrayDimension__Sequence__init(&e->layout.dim, 1) &&
           rosidl_runtime_c__String__assign(&e->layout.dim.data[0].label, "cables") &&
           rosidl_runtime_c__double__Sequence__init(&e->data, (size_t)m) &&
           sensor_msgs__msg__JointState__init(&io->joints) &&
           sensor_msgs__msg__JointState__init(&io->joints_out) &&
           std_msgs__msg__Float64MultiArray__init(&io->effort_in) &&
           cdpr_msgs__msg__PoseEstimate__init(&io->pose_out) &&
           rosidl_runtime_c__String__assign(&io->pose_out.header.frame_id, "base") &&
           rosidl_runtime_c__double__Sequence__init(&io->pose_out.pose, (size_t)pose_size) &&
           rosidl_runtime_c__double__Sequence__init(&io->pose_out.velocity, (size_t)pose_size) &&
           rosidl_runtime_c__boolean__Sequence__init(&io->pose_out.cable_used, (size_t)m) &&
           rosidl_runtime_c__double__Sequence__init(&io->pose_out.tension, (size_t)m);
  if (!ok) {
    cdpr_io_destroy(io);
    return NULL;
  }
  e->layout.dim.data[0].size = (uint32_t)m;
  e->layout.dim.data[0].stride = (uint32_t)m;
  so->dof = (uint8_t)dof;
  if (sem_init(&io->arrival, 0, 0) != 0) {
    cdpr_io_destroy(io);
    return NULL;
  }
  io->arrival_ready = 1;
  if (threaded) {
    if (sem_init(&io->ready, 0, 0) != 0) {
      cdpr_io_destroy(io);
      return NULL;
    }
    if (pthread_create(&io->thread, NULL, publisher_main, io) != 0) {
      sem_destroy(&io->ready);
      cdpr_io_destroy(io);
      return NULL;
    }
    io->threaded = 1;
    if (fifo_priority > 0) {
      struct sched_param sp = {.sched_priority = fifo_priority};
      pthread_setschedparam(io->thread, SCHED_FIFO, &sp); /* not allowed: stays normal */
    }
  }
  return io;
}

/* Publish what is queued, then stop the publisher thread (before rclpy destroys the
 * publishers). Idempotent. */
void cdpr_io_stop(cdpr_io_t *io) {
  if (!io || !io->threaded) return;
  atomic_store(&io->stop, 1);
  sem_post(&io->ready);
  pthread_join(io->thread, NULL);
  sem_destroy(&io->ready);
  io->threaded = 0;
}

/* Setpoints the ring had no room for, and queued but not yet published. */
uint64_t cdpr_io_dropped(const cdpr_io_t *io) { return atomic_load(&io->dropped); }
/* PoseEstimates the pose ring had no room for. */
uint64_t cdpr_io_poses_dropped(const cdpr_io_t *io) { return atomic_load(&io->pose_dropped); }
/* The longest publish of the publisher thread since the last call [ns]; resets it. */
int64_t cdpr_io_take_max_publish_ns(cdpr_io_t *io) { return atomic_exchange(&io->max_publish_ns, 0); }

uint64_t cdpr_io_queued(const cdpr_io_t *io) {
  return atomic_load(&io->head) - atomic_load(&io->tail);
}

void cdpr_io_unwatch(cdpr_io_t *io);

void cdpr_io_destroy(cdpr_io_t *io) {
  if (!io) return;
  cdpr_io_stop(io);
  cdpr_io_unwatch(io);
  if (io->arrival_ready) sem_destroy(&io->arrival);
  cdpr_msgs__msg__PlatformState__fini(&io->state);
  cdpr_msgs__msg__PlatformState__fini(&io->state_out);
  cdpr_msgs__msg__WinchSetpoint__fini(&io->command);
  cdpr_msgs__msg__WinchSetpoint__fini(&io->setpoint);
  std_msgs__msg__Float64MultiArray__fini(&io->effort);
  sensor_msgs__msg__JointState__fini(&io->joints);
  sensor_msgs__msg__JointState__fini(&io->joints_out);
  std_msgs__msg__Float64MultiArray__fini(&io->effort_in);
  cdpr_msgs__msg__PoseEstimate__fini(&io->pose_out);
  free(io);
}

const char *cdpr_io_error(const cdpr_io_t *io) { return io->error; }

static int32_t failed(cdpr_io_t *io, rcl_ret_t ret) {
  snprintf(io->error, sizeof io->error, "%s", rcl_get_error_string().str);
  rcl_reset_error();
  return (int32_t)ret;
}

/* rcl_take that keeps the arrived/taken counts of the watched subscription: a take counts
 * one; a take that finds nothing marks every message reported before it as gone (taken or
 * dropped by a full history), while a callback that comes after its message was taken
 * leaves nothing pending. */
static rcl_ret_t take_counted(cdpr_io_t *io, const rcl_subscription_t *sub, void *msg,
                              rmw_message_info_t *info) {
  const long long reported = atomic_load(&io->arrived_total);
  rcl_ret_t ret = rcl_take(sub, msg, info, NULL);
  if (sub != io->watched) return ret;
  if (ret == RCL_RET_OK) {
    atomic_fetch_add(&io->taken_total, 1);
  } else if (ret == RCL_RET_SUBSCRIPTION_TAKE_FAILED) {
    long long taken = atomic_load(&io->taken_total);
    while (taken < reported && !atomic_compare_exchange_weak(&io->taken_total, &taken, reported)) {
    }
  }
  return ret;
}

static int64_t stamp_of(const builtin_interfaces__msg__Time *t) {
  return (int64_t)t->sec * 1000000000 + t->nanosec;
}

/* The pose coordinates of node.pose_from_state: planar (x, y), planar with yaw
 * (x, y, rpy[2]) or spatial (x, y, z, rpy). */
static int32_t decode(const cdpr_io_t *io, const cdpr_msgs__msg__PlatformState *s, cdpr_state_t *o) {
  const size_t m = s->cable_intact.size;
  if (s->dof != io->dof || (m != 0 && m != (size_t)io->m)) return CDPR_IO_STATE_WRONG_ROBOT;
  const geometry_msgs__msg__Point *p = &s->pose.position;
  const geometry_msgs__msg__Vector3 *v = &s->twist.linear;
  const double *rpy = s->rpy.data, *rate = s->rpy_rate.data;
  const size_t nr = s->rpy.size, nrr = s->rpy_rate.size;
  double x[CDPR_IO_MAX_POSE], xd[CDPR_IO_MAX_POSE];
  int k = 0;
  if (io->dof == 2) {
    x[0] = p->x, x[1] = p->y, xd[0] = v->x, xd[1] = v->y, k = 2;
  } else if (io->dof == 3) {
    if (nr < 3 || nrr < 3) return CDPR_IO_STATE_SHORT_RPY;
    x[0] = p->x, x[1] = p->y, x[2] = rpy[2];
    xd[0] = v->x, xd[1] = v->y, xd[2] = rate[2], k = 3;
  } else {
    x[0] = p->x, x[1] = p->y, x[2] = p->z, xd[0] = v->x, xd[1] = v->y, xd[2] = v->z, k = 3;
    for (size_t i = 0; i < nr && k + (int)i < CDPR_IO_MAX_POSE; ++i) x[k + i] = rpy[i];
    for (size_t i = 0; i < nrr && k + (int)i < CDPR_IO_MAX_POSE; ++i) xd[k + i] = rate[i];
    if (k + nr != (size_t)io->pose_size || k + nrr != (size_t)io->pose_size)
      return CDPR_IO_STATE_BAD_RPY;
    k = io->pose_size;
  }
  if (k != io->pose_size) return CDPR_IO_STATE_BAD_RPY;
  for (int i = 0; i < k; ++i)
    if (!isfinite(x[i]) || !isfinite(xd[i])) return CDPR_IO_STATE_NOT_FINITE;
  memcpy(o->x, x, sizeof x);
  memcpy(o->xd, xd, sizeof xd);
  o->stamp_sec = s->header.stamp.sec;
  o->stamp_nanosec = s->header.stamp.nanosec;
  o->newest_ns = stamp_of(&s->header.stamp);
  o->n_intact = (int32_t)m;
  for (size_t i = 0; i < m; ++i) o->intact[i] = s->cable_intact.data[i] ? 1 : 0;
  return CDPR_IO_STATE_OK;
}

/* Take every waiting PlatformState (read, update, write: the valid one with the newest
 * stamp ends up in `out`; see cdpr_state_t for what is dropped as older or stale).
 * Returns the rcl code of a failed take, else 0; out->taken / rejected / older / stale /
 * error say what came. */
int32_t cdpr_io_take_states(cdpr_io_t *io, const rcl_subscription_t *sub, cdpr_state_t *out) {
  out->taken = out->rejected = out->older = out->stale = out->kept = 0;
  out->ahead = out->zero = out->wrong_frame = 0;
  int64_t now = 0;
  if (io->watched) /* what arrived so far is taken now: no wake-up for it */
    while (sem_trywait(&io->arrival) == 0) {
    }
  for (;;) {
    rmw_message_info_t info = rmw_get_zero_initialized_message_info();
    rcl_ret_t ret = take_counted(io, sub, &io->state, &info);
    if (ret == RCL_RET_SUBSCRIPTION_TAKE_FAILED) return 0;
    if (ret != RCL_RET_OK) return failed(io, ret);
    out->taken++;
    const char *frame = io->state.header.frame_id.data ? io->state.header.frame_id.data : "";
    if (io->check_frame && strcmp(frame, io->expected_frame) != 0) {
      out->rejected++;
      out->wrong_frame++;
      out->error = CDPR_IO_STATE_WRONG_FRAME;
      snprintf(out->error_frame, sizeof out->error_frame, "%s", frame);
      continue;
    }
    /* A backlog (a reader repaired late, a replay) must not displace a newer state. */
    const int64_t stamp = stamp_of(&io->state.header.stamp);
    int ahead = 0;
    if (stamp == 0) out->zero++;
    if (out->max_ahead_ns > 0) {
      if (now == 0) now = wall_ns();
      if (stamp - now > out->max_ahead_ns) out->ahead++, ahead = 1;
    }
    if (stamp < out->newest_ns) {
      out->older++;
      if (out->newest_ns - stamp > out->max_lag_ns) out->stale++;
      continue;
    }
    if (out->max_source_age_ns > 0 && info.source_timestamp > 0) {
      if (now == 0) now = wall_ns();
      if (now - info.source_timestamp > out->max_source_age_ns) {
        out->stale++;
        continue;
      }
    }
    const int64_t newest = out->newest_ns;
    int32_t err = decode(io, &io->state, out);
    if (err != CDPR_IO_STATE_OK) {
      out->rejected++;
      out->error = err;
      out->error_dof = io->state.dof;
      out->error_cables = (int32_t)io->state.cable_intact.size;
      continue;
    }
    /* A stamp far ahead of the clock is used but sets no reference: one such state must
     * not make every real one after it look older. */
    if (ahead) out->newest_ns = newest;
    out->source_ns = info.source_timestamp;
    out->received_ns = info.received_timestamp;
    out->kept++;
  }
}

static int32_t publish_now(cdpr_io_t *io, const rcl_publisher_t *setpoint_pub,
                           const rcl_publisher_t *effort_pub, const cdpr_setpoint_t *in) {
  cdpr_msgs__msg__WinchSetpoint *s = &io->setpoint;
  const int32_t m = io->m, n = io->n;
  s->header.stamp.sec = (int32_t)(in->stamp_ns / 1000000000);
  s->header.stamp.nanosec = (uint32_t)(in->stamp_ns % 1000000000);
  s->state_stamp.sec = in->state_sec;
  s->state_stamp.nanosec = in->state_nanosec;
  s->state_source_time = in->state_source_ns;
  memcpy(s->forces.data, in->forces, (size_t)m * sizeof(double));
  memcpy(io->effort.data.data, in->effort ? in->effort : in->forces, (size_t)m * sizeof(double));
  /* the setpoint's cycle mod 2^32: effort arrays can be counted and paired (a forward
   * command controller reads only data) */
  for (int32_t i = 0; i < m; ++i) s->cable_active.data[i] = in->active[i] != 0;
  memcpy(s->desired_wrench.data, in->desired, (size_t)n * sizeof(double));
  memcpy(s->achieved_wrench.data, in->achieved, (size_t)n * sizeof(double));
  s->method = in->method;
  if (!s->method_name.data || strcmp(s->method_name.data, in->method_name) != 0)
    if (!rosidl_runtime_c__String__assign(&s->method_name, in->method_name))
      return (int32_t)RCL_RET_BAD_ALLOC;
  s->wrench_met = in->wrench_met != 0;
  s->residual_norm = in->residual_norm;
  s->compute_time = in->compute_time;
  s->cycle = in->cycle;
  s->param_generation = in->generation;
  rcl_ret_t ret = rcl_publish(setpoint_pub, s, NULL);
  if (ret != RCL_RET_OK) return failed(io, ret);
  ret = rcl_publish(effort_pub, &io->effort, NULL);
  if (ret != RCL_RET_OK) return failed(io, ret);
  return 0;
}

/* Publish one setpoint on both topics, now or (threaded) through the ring. Returns 0 or
 * the rcl code of the failed publish (an invalid context while shutting down, for
 * instance; threaded: of an earlier setpoint, which the thread reports this way). */
int32_t cdpr_io_publish(cdpr_io_t *io, const rcl_publisher_t *setpoint_pub,
                        const rcl_publisher_t *effort_pub, const cdpr_setpoint_t *in) {
  if (!io->threaded) return publish_now(io, setpoint_pub, effort_pub, in);
  int32_t err = atomic_load(&io->thread_error);
  if (err != 0) return err; /* io->error holds the thread's rcl message */
  unsigned long long head = atomic_load_explicit(&io->head, memory_order_relaxed);
  if (head - atomic_load_explicit(&io->tail, memory_order_acquire) >= CDPR_IO_RING) {
    atomic_fetch_add(&io->dropped, 1);
    return 0;
  }
  slot_t *s = &io->ring[head % CDPR_IO_RING];
  const int32_t m = io->m, n = io->n;
  memcpy(s->forces, in->forces, (size_t)m * sizeof(double));
  memcpy(s->active, in->active, (size_t)m);
  memcpy(s->desired, in->desired, (size_t)n * sizeof(double));
  memcpy(s->achieved, in->achieved, (size_t)n * sizeof(double));
  snprintf(s->method_name, sizeof s->method_name, "%s", in->method_name);
  s->head = *in;
  if (in->effort) memcpy(s->effort, in->effort, (size_t)m * sizeof(double));
  s->head.forces = s->forces, s->head.active = s->active;
  s->head.effort = in->effort ? s->effort : NULL;
  s->head.desired = s->desired, s->head.achieved = s->achieved;
  s->head.method_name = s->method_name;
  s->setpoint_pub = setpoint_pub, s->effort_pub = effort_pub;
  atomic_store_explicit(&io->head, head + 1, memory_order_release);
  sem_post(&io->ready);
  return 0;
}

/* Called by the middleware's listener thread for each new message of the watched
 * subscription. */
static void on_arrival(const void *user_data, size_t number_of_events) {
  cdpr_io_t *io = (cdpr_io_t *)user_data;
  atomic_fetch_add(&io->arrived_total, (long long)number_of_events);
  if (number_of_events > 0) sem_post(&io->arrival);
}

/* Count the arrivals on `sub` (it must be in no executor: rcl keeps one callback per
 * subscription). Returns 0 or the rcl code. */
int32_t cdpr_io_watch(cdpr_io_t *io, const rcl_subscription_t *sub) {
  rcl_ret_t ret = rcl_subscription_set_on_new_message_callback(sub, on_arrival, io);
  if (ret != RCL_RET_OK) return failed(io, ret);
  io->watched = sub;
  return 0;
}

void cdpr_io_unwatch(cdpr_io_t *io) {
  if (!io->watched) return;
  if (rcl_subscription_set_on_new_message_callback(io->watched, NULL, NULL) != RCL_RET_OK)
    rcl_reset_error();
  io->watched = NULL;
}

static int took_arrival(cdpr_io_t *io) {
  if (sem_trywait(&io->arrival) != 0) return 0;
  while (sem_trywait(&io->arrival) == 0) { /* several arrivals: one cycle takes them all */
  }
  return 1;
}

/* Forget the arrivals counted so far: the caller takes the watched subscription's
 * messages itself (the force node's rclpy take of JointState) and is about to. */
void cdpr_io_drain_arrivals(cdpr_io_t *io) {
  if (io->watched)
    while (sem_trywait(&io->arrival) == 0) {
    }
}

/* Sleep until a message arrives on the watched subscription that was not taken yet, or
 * until the CLOCK_MONOTONIC time deadline_ns; the last spin_ns before it are busy-waited
 * (a sleep wakes 40 us late at p50 and 150 us at p99 on this VM, a spin ~0). Returns 1
 * for an arrival, 0 at the deadline. Blocks without the GIL (ctypes releases it). */
int32_t cdpr_io_wait_arrival(cdpr_io_t *io, int64_t deadline_ns, int64_t spin_ns) {
  const int64_t wake = deadline_ns - (spin_ns > 0 ? spin_ns : 0);
  struct timespec ts = {.tv_sec = wake / 1000000000, .tv_nsec = wake % 1000000000};
  int ret;
  while ((ret = sem_clockwait(&io->arrival, CLOCK_MONOTONIC, &ts)) != 0 && errno == EINTR) {
  }
  int32_t arrived = ret == 0;
  if (arrived)
    took_arrival(io);
  else
    while (!arrived && now_ns() < deadline_ns) arrived = took_arrival(io);
  io->woke_ns = now_ns();
  return arrived;
}

/* Busy-wait until the CLOCK_MONOTONIC time deadline_ns (the force node's output phase: a
 * setpoint goes out at a fixed time after its cycle's start), or until a message waits
 * untaken on the watched subscription: the setpoint waiting then goes out at once and the
 * new state's cycle starts (its arrival is left counted for the next wait). A callback
 * that comes only after its message was taken releases nothing. Returns 1 for a message,
 * 0 at the deadline. */
int32_t cdpr_io_spin_until(cdpr_io_t *io, int64_t deadline_ns) {
  while (now_ns() < deadline_ns)
    if (io->watched && atomic_load(&io->arrived_total) > atomic_load(&io->taken_total)) return 1;
  return 0;
}

/* When the last cdpr_io_wait_arrival returned (CLOCK_MONOTONIC ns): the caller's time
 * after its return minus this is what it waited for the GIL. */
int64_t cdpr_io_woke_ns(const cdpr_io_t *io) { return io->woke_ns; }

/* Taken states must carry header.frame_id `frame` (NULL or "": any frame); 0 when it is
 * longer than CDPR_IO_FRAME - 1 bytes. */
int32_t cdpr_io_expect_frame(cdpr_io_t *io, const char *frame) {
  if (!frame || !frame[0]) {
    io->check_frame = 0;
    return 1;
  }
  if (strlen(frame) >= sizeof io->expected_frame) return 0;
  snprintf(io->expected_frame, sizeof io->expected_frame, "%s", frame);
  io->check_frame = 1;
  return 1;
}

/* The header frame of the published messages (both default to "base"); 0 on failure. */
int32_t cdpr_io_set_frame_id(cdpr_io_t *io, const char *frame_id) {
  return rosidl_runtime_c__String__assign(&io->setpoint.header.frame_id, frame_id) &&
         rosidl_runtime_c__String__assign(&io->state_out.header.frame_id, frame_id);
}

/* The header frame of the published PoseEstimates (the robot's base frame); 0 on failure. */
int32_t cdpr_io_set_pose_frame_id(cdpr_io_t *io, const char *frame_id) {
  return rosidl_runtime_c__String__assign(&io->pose_out.header.frame_id, frame_id);
}

/* ---- joint states in, pose estimates out (state_source joint_states) ----------------- */

/* The robot's m winch joints in cable order: names (each < CDPR_IO_JOINT bytes), the
 * per-cable maps g [m/rad], l_0 [m], k_f [N per effort unit] and the bounds of |q|,
 * |q_dot|, |e| (bound: 3 x m, row-major). Returns 1, or 0 for a name too long. */
int32_t cdpr_io_set_joints(cdpr_io_t *io, const char *const *names, const double *gain,
                           const double *l0, const double *tension_gain, const double *bound) {
  for (int32_t i = 0; i < io->m; ++i)
    if (strlen(names[i]) >= CDPR_IO_JOINT) return 0;
  for (int32_t i = 0; i < io->m; ++i) {
    snprintf(io->joint_names[i], CDPR_IO_JOINT, "%s", names[i]);
    io->joint_gain[i] = gain[i], io->joint_l0[i] = l0[i];
    io->joint_tension_gain[i] = tension_gain[i];
    for (int r = 0; r < 3; ++r) io->joint_bound[r][i] = bound[r * io->m + i];
  }
  io->cached_k = 0;
  io->joints_set = 1;
  return 1;
}

static const char *name_of(const rosidl_runtime_c__String *s) { return s->data ? s->data : ""; }

/* A message's name equals `want` byte for byte, length included (a name with a NUL inside
 * is not its prefix: rclpy would not take it for one either). */
static int same_name(const rosidl_runtime_c__String *s, const char *want) {
  const size_t n = strlen(want);
  return s->size == n && (n == 0 || (s->data && memcmp(s->data, want, n) == 0));
}

/* The message order of the robot's joints (io->perm) from the message's names: 0, or
 * CDPR_IO_JOINT_NAMES for unknown, missing or repeated names. The last list that matched
 * is cached: a broadcaster sends the same list every time (k string compares). */
static int32_t match_names(cdpr_io_t *io, const rosidl_runtime_c__String__Sequence *names) {
  const size_t k = names->size;
  if (k == (size_t)io->cached_k) {
    size_t j = 0;
    while (j < k && same_name(&names->data[j], io->cached_names[j])) ++j;
    if (j == k) return CDPR_IO_JOINT_OK;
  }
  if (k != (size_t)io->m) return CDPR_IO_JOINT_NAMES; /* each joint once, no other joint */
  int32_t perm[CDPR_IO_MAX_CABLES];
  for (int32_t i = 0; i < io->m; ++i) {
    int32_t found = -1;
    for (size_t j = 0; j < k; ++j)
      if (same_name(&names->data[j], io->joint_names[i])) {
        if (found >= 0) return CDPR_IO_JOINT_NAMES; /* repeated */
        found = (int32_t)j;
      }
    if (found < 0) return CDPR_IO_JOINT_NAMES; /* missing (then some name is unknown) */
    perm[i] = found;
  }
  /* m names, each robot joint once: no unknown name, and each fits CDPR_IO_JOINT */
  memcpy(io->perm, perm, sizeof perm);
  for (size_t j = 0; j < k; ++j)
    snprintf(io->cached_names[j], CDPR_IO_JOINT, "%s", name_of(&names->data[j]));
  io->cached_k = (int32_t)k;
  return CDPR_IO_JOINT_OK;
}

static int32_t decode_joints(cdpr_io_t *io, const sensor_msgs__msg__JointState *js,
                             cdpr_joints_t *o) {
  int32_t err = match_names(io, &js->name);
  const size_t k = js->name.size;
  if (!err && (js->position.size != k || js->velocity.size != k || js->effort.size != k))
    err = CDPR_IO_JOINT_SIZES;
  if (err) return err;
  const double *src[3] = {js->position.data, js->velocity.data, js->effort.data};
  double raw[3][CDPR_IO_MAX_CABLES];
  int finite = 1, inside = 1;
  for (int r = 0; r < 3; ++r)
    for (int32_t i = 0; i < io->m; ++i) {
      const double v = src[r][io->perm[i]];
      raw[r][i] = v;
      finite &= isfinite(v) != 0;
      inside &= fabs(v) <= io->joint_bound[r][i];
    }
  if (!finite) return CDPR_IO_JOINT_NOT_FINITE;
  if (!inside) return CDPR_IO_JOINT_BOUNDS;
  for (int32_t i = 0; i < io->m; ++i) {
    o->rho[i] = io->joint_l0[i] + io->joint_gain[i] * raw[0][i];
    o->rate[i] = io->joint_gain[i] * raw[1][i];
    o->tension[i] = io->joint_tension_gain[i] * raw[2][i];
  }
  return CDPR_IO_JOINT_OK;
}

/* Take one waiting JointState (each one feeds the detector: none is skipped). Returns 0
 * or the rcl code of a failed take; out->taken 0: none was waiting; out->error says
 * whether the taken one is usable (rho, rate, tension) or why not (sizes, names). */
int32_t cdpr_io_take_joint(cdpr_io_t *io, const rcl_subscription_t *sub, cdpr_joints_t *out) {
  out->taken = 0;
  out->error = CDPR_IO_JOINT_OK;
  if (!io->joints_set) {
    snprintf(io->error, sizeof io->error, "cdpr_io_set_joints was not called");
    return (int32_t)RCL_RET_ERROR;
  }
  rmw_message_info_t info = rmw_get_zero_initialized_message_info();
  rcl_ret_t ret = take_counted(io, sub, &io->joints, &info);
  if (ret == RCL_RET_SUBSCRIPTION_TAKE_FAILED) return 0;
  if (ret != RCL_RET_OK) return failed(io, ret);
  const sensor_msgs__msg__JointState *js = &io->joints;
  out->taken = 1;
  out->stamp_sec = js->header.stamp.sec;
  out->stamp_nanosec = js->header.stamp.nanosec;
  out->stamp_ns = stamp_of(&js->header.stamp);
  out->source_ns = info.source_timestamp;
  out->received_ns = info.received_timestamp;
  out->error = decode_joints(io, js, out);
  if (out->error) {
    out->n_names = (int32_t)js->name.size, out->n_position = (int32_t)js->position.size;
    out->n_velocity = (int32_t)js->velocity.size, out->n_effort = (int32_t)js->effort.size;
    size_t at = 0;
    out->names[0] = '\0';
    for (size_t j = 0; j < js->name.size && at + 1 < sizeof out->names; ++j) {
      int w = snprintf(out->names + at, sizeof out->names - at, j ? "\n%s" : "%s",
                       name_of(&js->name.data[j]));
      if (w < 0) break;
      at += (size_t)w;
    }
  }
  return 0;
}

/* ---- the simulator's cell interface: joint states out, effort arrays in ------------- */

/* The names of the published joint states (m, cable order); 1, or 0 when short of memory. */
int32_t cdpr_io_set_joint_names(cdpr_io_t *io, const char *const *names) {
  sensor_msgs__msg__JointState *js = &io->joints_out;
  const size_t m = (size_t)io->m;
  if (!rosidl_runtime_c__String__Sequence__init(&js->name, m) ||
      !rosidl_runtime_c__double__Sequence__init(&js->position, m) ||
      !rosidl_runtime_c__double__Sequence__init(&js->velocity, m) ||
      !rosidl_runtime_c__double__Sequence__init(&js->effort, m))
    return 0;
  for (size_t i = 0; i < m; ++i)
    if (!rosidl_runtime_c__String__assign(&js->name.data[i], names[i])) return 0;
  return 1;
}

/* Publish one joint state (m positions [rad], velocities [rad/s], efforts). 0 or the rcl
 * code. */
int32_t cdpr_io_publish_joints(cdpr_io_t *io, const rcl_publisher_t *pub, int64_t stamp_ns,
                               const double *position, const double *velocity,
                               const double *effort) {
  sensor_msgs__msg__JointState *js = &io->joints_out;
  const size_t bytes = (size_t)io->m * sizeof(double);
  js->header.stamp.sec = (int32_t)(stamp_ns / 1000000000);
  js->header.stamp.nanosec = (uint32_t)(stamp_ns % 1000000000);
  memcpy(js->position.data, position, bytes);
  memcpy(js->velocity.data, velocity, bytes);
  memcpy(js->effort.data, effort, bytes);
  rcl_ret_t ret = rcl_publish(pub, js, NULL);
  return ret == RCL_RET_OK ? 0 : failed(io, ret);
}

/* Take every waiting effort array; the last valid one (m finite entries) ends up in
 * out->effort (out->kept 1). Returns 0 or the rcl code of a failed take. */
int32_t cdpr_io_take_efforts(cdpr_io_t *io, const rcl_subscription_t *sub, cdpr_efforts_t *out) {
  out->taken = out->rejected = out->kept = 0;
  if (io->watched)
    while (sem_trywait(&io->arrival) == 0) {
    }
  for (;;) {
    rmw_message_info_t info = rmw_get_zero_initialized_message_info();
    rcl_ret_t ret = take_counted(io, sub, &io->effort_in, &info);
    if (ret == RCL_RET_SUBSCRIPTION_TAKE_FAILED) return 0;
    if (ret != RCL_RET_OK) return failed(io, ret);
    out->taken++;
    const rosidl_runtime_c__double__Sequence *d = &io->effort_in.data;
    int err = d->size != (size_t)io->m ? CDPR_IO_COMMAND_SIZE : 0;
    for (size_t i = 0; !err && i < d->size; ++i)
      if (!isfinite(d->data[i])) err = CDPR_IO_COMMAND_NOT_FINITE;
    if (err) {
      out->rejected++;
      out->error = err;
      out->error_size = (int32_t)d->size;
      const size_t n = d->size < CDPR_IO_MAX_CABLES ? d->size : CDPR_IO_MAX_CABLES;
      if (n) memcpy(out->error_value, d->data, n * sizeof(double));
      continue;
    }
    memcpy(out->effort, d->data, d->size * sizeof(double));
    out->kept = 1;
  }
}

static int32_t publish_pose_now(cdpr_io_t *io, const rcl_publisher_t *pub,
                                const cdpr_pose_t *in) {
  cdpr_msgs__msg__PoseEstimate *p = &io->pose_out;
  p->header.stamp.sec = in->stamp_sec;
  p->header.stamp.nanosec = in->stamp_nanosec;
  memcpy(p->pose.data, in->pose, (size_t)io->pose_size * sizeof(double));
  memcpy(p->velocity.data, in->velocity, (size_t)io->pose_size * sizeof(double));
  for (int32_t i = 0; i < io->m; ++i) p->cable_used.data[i] = in->used[i] != 0;
  memcpy(p->tension.data, in->tension, (size_t)io->m * sizeof(double));
  p->residual_norm = in->residual_norm;
  p->condition = in->condition;
  p->converged = in->converged != 0;
  p->iterations = in->iterations;
  p->cold_start = in->cold_start != 0;
  if (!p->status.data || strcmp(p->status.data, in->status) != 0)
    if (!rosidl_runtime_c__String__assign(&p->status, in->status))
      return (int32_t)RCL_RET_BAD_ALLOC;
  rcl_ret_t ret = rcl_publish(pub, p, NULL);
  return ret == RCL_RET_OK ? 0 : failed(io, ret);
}

/* Publish one PoseEstimate, now or (threaded) through the pose ring behind the
 * setpoints (a full ring drops the newest pose and counts it: the loop never waits). */
int32_t cdpr_io_publish_pose(cdpr_io_t *io, const rcl_publisher_t *pub, const cdpr_pose_t *in) {
  if (!io->threaded) return publish_pose_now(io, pub, in);
  int32_t err = atomic_load(&io->thread_error);
  if (err != 0) return err;
  unsigned long long head = atomic_load_explicit(&io->pose_head, memory_order_relaxed);
  if (head - atomic_load_explicit(&io->pose_tail, memory_order_acquire) >= CDPR_IO_POSE_RING) {
    atomic_fetch_add(&io->pose_dropped, 1);
    return 0;
  }
  pose_slot_t *s = &io->pose_ring[head % CDPR_IO_POSE_RING];
  const size_t ps = (size_t)io->pose_size, m = (size_t)io->m;
  memcpy(s->pose, in->pose, ps * sizeof(double));
  memcpy(s->velocity, in->velocity, ps * sizeof(double));
  memcpy(s->used, in->used, m);
  memcpy(s->tension, in->tension, m * sizeof(double));
  snprintf(s->status, sizeof s->status, "%s", in->status ? in->status : "");
  s->head = *in;
  s->head.pose = s->pose, s->head.velocity = s->velocity, s->head.used = s->used;
  s->head.tension = s->tension, s->head.status = s->status;
  s->pub = pub;
  atomic_store_explicit(&io->pose_head, head + 1, memory_order_release);
  sem_post(&io->ready);
  return 0;
}

/* ---- the simulator's side ------------------------------------------------------------ */

/* Take every waiting WinchSetpoint; of the valid ones, the one answering the newest state
 * (state_stamp) ends up in `out`; answers to states stamped before out->min_stamp_ns are
 * counted in out->stale, answers to older states than the kept one in out->older, and
 * both dropped. Returns 0 or the rcl code of a failed take. */
int32_t cdpr_io_take_setpoints(cdpr_io_t *io, const rcl_subscription_t *sub,
                               cdpr_command_t *out) {
  out->taken = out->rejected = out->older = out->stale = 0;
  if (io->watched)
    while (sem_trywait(&io->arrival) == 0) {
    }
  for (;;) {
    rmw_message_info_t info = rmw_get_zero_initialized_message_info();
    rcl_ret_t ret = take_counted(io, sub, &io->command, &info);
    if (ret == RCL_RET_SUBSCRIPTION_TAKE_FAILED) return 0;
    if (ret != RCL_RET_OK) return failed(io, ret);
    out->taken++;
    const cdpr_msgs__msg__WinchSetpoint *c = &io->command;
    const size_t n = c->forces.size;
    int err = n != (size_t)io->m ? CDPR_IO_COMMAND_SIZE : 0;
    for (size_t i = 0; !err && i < n; ++i)
      if (!isfinite(c->forces.data[i])) err = CDPR_IO_COMMAND_NOT_FINITE;
    if (err) {
      out->rejected++;
      out->error = err;
      out->error_size = (int32_t)n;
      continue;
    }
    /* The newest answer wins, whatever order a backlog delivers them in. */
    const int64_t answers = stamp_of(&c->state_stamp);
    if (answers < out->min_stamp_ns) {
      out->stale++;
      continue;
    }
    if (answers < out->state_stamp_ns) {
      out->older++;
      continue;
    }
    out->negative = 0;
    for (size_t i = 0; i < n; ++i) {
      out->forces[i] = c->forces.data[i];
      if (c->forces.data[i] < 0.0) out->negative = 1;
    }
    out->method = c->method;
    out->state_stamp_ns = answers;
  }
}

static void set_xyz(double *dst_x, double *dst_y, double *dst_z, const double *v) {
  *dst_x = v[0], *dst_y = v[1], *dst_z = v[2];
}

/* Publish one PlatformState from what the simulator computed. Returns 0 or the rcl code. */
int32_t cdpr_io_publish_state(cdpr_io_t *io, const rcl_publisher_t *pub,
                              const cdpr_platform_t *in) {
  cdpr_msgs__msg__PlatformState *s = &io->state_out;
  s->header.stamp.sec = (int32_t)(in->stamp_ns / 1000000000);
  s->header.stamp.nanosec = (uint32_t)(in->stamp_ns % 1000000000);
  geometry_msgs__msg__Pose *pose = &s->pose;
  set_xyz(&pose->position.x, &pose->position.y, &pose->position.z, in->r);
  pose->orientation.x = in->q[0], pose->orientation.y = in->q[1];
  pose->orientation.z = in->q[2], pose->orientation.w = in->q[3];
  set_xyz(&s->twist.linear.x, &s->twist.linear.y, &s->twist.linear.z, in->v);
  set_xyz(&s->twist.angular.x, &s->twist.angular.y, &s->twist.angular.z, in->omega);
  set_xyz(&s->accel.linear.x, &s->accel.linear.y, &s->accel.linear.z, in->a);
  set_xyz(&s->accel.angular.x, &s->accel.angular.y, &s->accel.angular.z, in->omega_dot);
  memcpy(s->rpy.data, in->rpy, 3 * sizeof(double));
  memcpy(s->rpy_rate.data, in->rpy_rate, 3 * sizeof(double));
  for (int32_t i = 0; i < io->m; ++i) s->cable_intact.data[i] = in->intact[i] != 0;
  memcpy(s->applied_forces.data, in->applied, (size_t)io->m * sizeof(double));
  s->step = in->step;
  s->command_age = in->command_age;
  s->drive_state = in->drive_state;
  rcl_ret_t ret = rcl_publish(pub, s, NULL);
  return ret == RCL_RET_OK ? 0 : failed(io, ret);
}
