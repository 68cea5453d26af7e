/* ode_worm.c: the snakejax worm rebuilt in ODE, one rollout of the original's objective.
 *
 * Compiled at run time by experiments/ode_reference.py (cc -shared -fPIC ... -lode) and
 * called through ctypes; see that file's docstring for the model, units and settings.
 * Mirrors snakejax/control/controller.py (tent basis), snakejax/control/gait.py (hard
 * march/pause switching, constant pause) and snakejax/task/objective.py (score, fall rule).
 *
 * Joint sign: ODE's hinge angle is body 1's rotation relative to body 2 about the axis and
 * dJointAddHingeTorque turns body 1 along +axis.  With body 1 = parent, body 2 = child and
 * the axis along -y, a positive angle and a positive torque pitch the child nose-down about
 * +y, exactly snakejax's q and tau.
 */
#include <ode/ode.h>
#include <math.h>
#include <stdlib.h>

/* Every field a double so that the ctypes mirror has no padding questions. */
typedef struct {
    double n_segments, n_muscles, n_nodes, n_cycles, stops, max_steps;
    double side, mass, hinge_height, amplitude, dt, march_time, max_pause, pause_torque;
    double straight_tol, still_tol, joint_limit, joint_damping, mu, contact_erp, contact_cfm;
    double gravity, roll_threshold, blowup_speed;
} WormConfig;

enum { R_SCORE, R_SPEED, R_DISTANCE, R_TIME, R_MAX_ROLL, R_FELL, R_BLEW_UP, R_COMPLETED,
       R_ANCHOR_DRIFT, R_STEPS, R_CYCLES, N_RESULT };

#define MAX_BODIES 64
#define MAX_MUSCLES 16
#define CONTACTS_PER_BOX 4

int worm_n_result(void) { return N_RESULT; }
int worm_config_size(void) { return (int)sizeof(WormConfig); }

/* Periodic tent B_j(phase) of node j/n, half-width 1/n (snakejax.control.controller.tent_basis). */
static double tent(double phase, int j, int n) {
    if (n == 1) return 1.0;
    double d = fmod(phase - (double)j / n + 0.5, 1.0);
    if (d < 0) d += 1.0;
    d -= 0.5;
    double b = 1.0 - n * fabs(d);
    return b > 0 ? b : 0.0;
}

/* Muscle torques tau_k(t) = A sum_j (w_kj - 1/2) B_j(t / T), k = 0..nm-1. */
void worm_muscle_torques(const double *weights, int nm, int nn, double period, double amplitude,
                         double t, double *out) {
    double phase = t / period;
    for (int k = 0; k < nm; k++) {
        double s = 0.0;
        for (int j = 0; j < nn; j++) s += (weights[k * nn + j] - 0.5) * tent(phase, j, nn);
        out[k] = amplitude * s;
    }
}

static void centre_of_mass(dBodyID *b, int nb, double *c) {  /* equal masses */
    c[0] = c[1] = c[2] = 0.0;
    for (int i = 0; i < nb; i++) {
        const dReal *p = dBodyGetPosition(b[i]);
        for (int a = 0; a < 3; a++) c[a] += p[a] / nb;
    }
}

static double worst_roll_sin(dBodyID *b, int nb) {  /* |local y . world z| of any segment */
    double m = 0.0;
    for (int i = 0; i < nb; i++) {
        double s = fabs(dBodyGetRotation(b[i])[9]);  /* row 2, column 1 of the 3x4 matrix */
        if (s > m) m = s;
    }
    return m;
}

static double anchor_gap(dJointID *j, int nj) {  /* largest |anchor1 - anchor2| now */
    double m = 0.0;
    for (int i = 0; i < nj; i++) {
        dVector3 a, b;
        dJointGetHingeAnchor(j[i], a);
        dJointGetHingeAnchor2(j[i], b);
        double d = sqrt((a[0] - b[0]) * (a[0] - b[0]) + (a[1] - b[1]) * (a[1] - b[1]) + (a[2] - b[2]) * (a[2] - b[2]));
        if (d > m) m = d;
    }
    return m;
}

static int runaway(dBodyID *b, int nb, double limit) {  /* non-finite or too fast */
    for (int i = 0; i < nb; i++) {
        const dReal *v = dBodyGetLinearVel(b[i]), *w = dBodyGetAngularVel(b[i]);
        for (int a = 0; a < 3; a++)
            if (!isfinite(v[a]) || !isfinite(w[a]) || fabs(v[a]) >= limit || fabs(w[a]) >= limit) return 1;
    }
    return 0;
}

static void add_ground_contacts(dWorldID w, dJointGroupID group, dGeomID plane, dGeomID box, dBodyID body,
                                const WormConfig *c) {
    dContact con[CONTACTS_PER_BOX];
    int n = dCollide(box, plane, CONTACTS_PER_BOX, &con[0].geom, sizeof(dContact));
    for (int i = 0; i < n; i++) {
        con[i].surface.mode = dContactApprox1 | dContactSoftERP | dContactSoftCFM;
        con[i].surface.mu = c->mu;
        con[i].surface.soft_erp = c->contact_erp;
        con[i].surface.soft_cfm = c->contact_cfm;
        dJointAttach(dJointCreateContact(w, group, &con[i]), body, 0);
    }
}

/* One rollout.  muscle_map: (nj, nm) row-major; weights: (nm, nn) row-major; result: N_RESULT
 * doubles (see the enum).  tau_log / q_log: NULL, or log_steps x nj joint torques (muscle or
 * pause, before damping) and angles per step.  Returns 0, or -1 for bad sizes. */
int worm_run(const WormConfig *c, const double *muscle_map, const double *weights, double period,
             double *result, double *tau_log, double *q_log, int log_steps) {
    static int initialised = 0;
    int nb = (int)c->n_segments, nj = nb - 1, nm = (int)c->n_muscles, nn = (int)c->n_nodes;
    int n_cycles = (int)c->n_cycles;
    long max_steps = (long)c->max_steps;
    if (nb < 2 || nb > MAX_BODIES || nm < 1 || nm > MAX_MUSCLES || nn < 1 || period <= 0 || c->dt <= 0) return -1;
    if (!initialised) { dInitODE2(0); initialised = 1; }
    double a = c->side;

    dWorldID world = dWorldCreate();
    dWorldSetGravity(world, 0, 0, -c->gravity);
    dGeomID plane = dCreatePlane(0, 0, 0, 1, 0);
    dJointGroupID group = dJointGroupCreate(0);
    dBodyID body[MAX_BODIES];
    dGeomID box[MAX_BODIES];
    dJointID hinge[MAX_BODIES];
    for (int i = 0; i < nb; i++) {
        dMass m;
        body[i] = dBodyCreate(world);
        dMassSetBoxTotal(&m, c->mass, a, a, a);  /* inertia m a^2 / 6 about every centre axis */
        dBodySetMass(body[i], &m);
        dBodySetPosition(body[i], i * a, 0, a / 2);
        box[i] = dCreateBox(0, a, a, a);
        dGeomSetBody(box[i], body[i]);
    }
    for (int j = 0; j < nj; j++) {
        hinge[j] = dJointCreateHinge(world, 0);
        dJointAttach(hinge[j], body[j], body[j + 1]);
        dJointSetHingeAnchor(hinge[j], (j + 0.5) * a, 0, a / 2 + c->hinge_height);
        dJointSetHingeAxis(hinge[j], 0, -1, 0);
        if (c->stops) {
            dJointSetHingeParam(hinge[j], dParamLoStop, -c->joint_limit);
            dJointSetHingeParam(hinge[j], dParamHiStop, c->joint_limit);
        }
    }

    double c0[3], end_com[3] = {0, 0, 0}, end_time = 0, max_sin = 0, drift = 0;
    double q[MAX_BODIES], qd[MAX_BODIES], tau[MAX_BODIES], mt[MAX_MUSCLES];
    int marching = 1, cycles = 0, done = 0, blew = 0;
    double phase_start = 0;
    long k;
    centre_of_mass(body, nb, c0);
    for (k = 0; k < max_steps; k++) {
        double t = k * c->dt, qmax = 0, qdmax = 0;
        for (int j = 0; j < nj; j++) {
            q[j] = dJointGetHingeAngle(hinge[j]);
            qd[j] = dJointGetHingeAngleRate(hinge[j]);
            if (fabs(q[j]) > qmax) qmax = fabs(q[j]);
            if (fabs(qd[j]) > qdmax) qdmax = fabs(qd[j]);
        }
        /* gait.MarchPause, hard switching */
        double elapsed = t - phase_start;
        int march_over = marching && elapsed >= c->march_time;
        int pause_over = !marching && (elapsed >= c->max_pause || (qmax < c->straight_tol && qdmax < c->still_tol));
        if (march_over || pause_over) { marching = !marching; phase_start = t; }
        cycles += pause_over;
        /* objective.ObjectiveMonitor: the window closes at the step the last pause ends */
        double roll = worst_roll_sin(body, nb);
        if (roll > max_sin) max_sin = roll;
        if (cycles >= n_cycles) {
            centre_of_mass(body, nb, end_com);
            end_time = t;
            done = 1;
            break;
        }
        if (marching) {
            worm_muscle_torques(weights, nm, nn, period, c->amplitude, t - phase_start, mt);
            for (int j = 0; j < nj; j++) {
                tau[j] = 0;
                for (int m = 0; m < nm; m++) tau[j] += muscle_map[j * nm + m] * mt[m];
            }
        } else {
            for (int j = 0; j < nj; j++)
                tau[j] = fabs(q[j]) > c->straight_tol ? (q[j] > 0 ? -c->pause_torque : c->pause_torque) : 0.0;
        }
        if (k < log_steps) {
            for (int j = 0; j < nj; j++) {
                if (tau_log) tau_log[k * nj + j] = tau[j];
                if (q_log) q_log[k * nj + j] = q[j];
            }
        }
        for (int j = 0; j < nj; j++) dJointAddHingeTorque(hinge[j], tau[j] - c->joint_damping * qd[j]);
        for (int i = 0; i < nb; i++) add_ground_contacts(world, group, plane, box[i], body[i], c);
        dWorldStep(world, c->dt);
        dJointGroupEmpty(group);
        double gap = anchor_gap(hinge, nj);
        if (gap > drift) drift = gap;
        if (runaway(body, nb, c->blowup_speed)) { blew = 1; k++; break; }
    }

    if (!done) centre_of_mass(body, nb, end_com);  /* an unfinished run: where it got to */
    double elapsed = done ? end_time : k * c->dt;
    double distance = end_com[0] - c0[0];
    double speed = elapsed > 0 ? distance / elapsed : 0.0;
    int fell = max_sin > sin(c->roll_threshold);
    for (int i = 0; i < N_RESULT; i++) result[i] = 0;
    result[R_SCORE] = done && !blew && !fell ? speed : 0.0;
    result[R_SPEED] = blew ? NAN : speed;
    result[R_DISTANCE] = blew ? NAN : distance;
    result[R_TIME] = elapsed;
    result[R_MAX_ROLL] = asin(max_sin < 1.0 ? max_sin : 1.0);
    result[R_FELL] = fell;
    result[R_BLEW_UP] = blew;
    result[R_COMPLETED] = done;
    result[R_ANCHOR_DRIFT] = drift;
    result[R_STEPS] = (double)k;
    result[R_CYCLES] = cycles;

    dJointGroupDestroy(group);
    for (int i = 0; i < nb; i++) dGeomDestroy(box[i]);
    dGeomDestroy(plane);
    dWorldDestroy(world);
    return 0;
}
