// ode_world.cc: B copies of the snakejax worm in ODE, stepped under joint torques given each step.
//
// Built at first use by snakejax/witness/ode.py against the system's libode (Debian: libode-dev)
// and called through ctypes.  No controller here: the torques come from snakejax's own gait code.
//
// Model: n boxes of side a and mass m (dMassSetBoxTotal: inertia m a^2/6), lying straight along
// +x in the start pose given; a hinge between neighbours at the shared face centre, hinge_height
// above it, about the spec's axis.  ODE's hinge angle is body 1's rotation relative to body 2 about
// the axis, and dJointAddHingeTorque turns body 1 along +axis: with body 1 = parent, body 2 = child
// and the axis -u (u the snakejax axis), ODE's angle and torque are snakejax's q and tau.
// Viscous joint damping is applied explicitly; stops are ODE's dParamLoStop/HiStop.
// Ground: the plane z = slope x (normal (-s, 0, 1)/sqrt(1+s^2)) or, given height samples, an ODE
// height field over the same world rectangle.  ODE's height field has its heights along its local
// y axis, width samples along local x and depth samples along local z, centred on the geom: the
// geom is turned +90 deg about x (local x, y, z -> world x, z, -y), so depth sample j lies at
// world y = cy + half_y - j spacing, and the caller's rows (row r at y = cy - half_y + r spacing)
// are stored in reverse.  No wrap; a thick slab below the lowest sample.
// Contacts: boxes against the ground (up to 4 points a box on the plane, 16 on the height field)
// and, with self-collision, box against box for every non-adjacent pair; soft ERP/CFM per
// contact, the same for plane and height field, friction dContactApprox1 with coefficient mu.
// Stepper: dWorldStep (the big-matrix LCP).
#include <ode/ode.h>
#include <cmath>
#include <cstdarg>
#include <vector>

namespace {

struct Config {  // every field a double: the ctypes mirror needs no padding rules
    double n_segments, side, mass, hinge_height, joint_damping, joint_limit, stops, self_collision;
    double mu, ground_erp, ground_cfm, self_erp, self_cfm, gravity, slope, blowup_speed;
};

constexpr int kPlaneContacts = 4;
constexpr int kHeightfieldContacts = 16;
constexpr int kSelfContacts = 8;
constexpr int kMaxContacts = kHeightfieldContacts > kSelfContacts ? kHeightfieldContacts : kSelfContacts;
constexpr double kHeightfieldThickness = 10.0;  // slab below the lowest sample (length units)

struct Worm {
    dWorldID world;
    dGeomID ground;
    dJointGroupID group;
    std::vector<dBodyID> body;
    std::vector<dGeomID> box;
    std::vector<dJointID> hinge;
};

struct World {
    Config c;
    std::vector<Worm> worms;
    std::vector<double> heights;  // ODE's sample order (depth-major), shared by every copy
    dHeightfieldDataID hfield = nullptr;
    int ground_contacts = kPlaneContacts;
};

void add_contacts(World *w, Worm &k, dGeomID g1, dGeomID g2, dBodyID b1, dBodyID b2, int max, double erp,
                  double cfm) {
    dContact con[kMaxContacts];
    int n = dCollide(g1, g2, max, &con[0].geom, sizeof(dContact));
    for (int i = 0; i < n; i++) {
        con[i].surface.mode = dContactApprox1 | dContactSoftERP | dContactSoftCFM;
        con[i].surface.mu = w->c.mu;
        con[i].surface.soft_erp = erp;
        con[i].surface.soft_cfm = cfm;
        dJointAttach(dJointCreateContact(k.world, k.group, &con[i]), b1, b2);
    }
}

long g_messages = 0;  // ODE's solver messages (e.g. "LCP internal error"), counted, not printed

void count_message(int, const char *, va_list) { g_messages++; }

}  // namespace

extern "C" {

long ow_messages() { return g_messages; }

int ow_config_size() { return (int)sizeof(Config); }

// A world of `copies` worms; axes: (nj, 3) snakejax hinge axes in the parent frame (straight pose:
// every frame is the world's).  heights: null for the plane of c->slope, else the ground's
// (nrow, ncol) samples, row-major, row r at y = cy - half_y + r spacing and column l at
// x = cx - half_x + l spacing (half_x = (ncol - 1) spacing / 2, half_y = (nrow - 1) spacing / 2).
// Returns an opaque handle, or null for bad sizes.
void *ow_create(const Config *c, const double *axes, int copies, const double *heights, int nrow, int ncol,
                double spacing, double cx, double cy) {
    static bool initialised = false;
    int nb = (int)c->n_segments;
    if (nb < 2 || copies < 1) return nullptr;
    if (heights && (nrow < 2 || ncol < 2 || !(spacing > 0))) return nullptr;
    if (!initialised) {
        dInitODE2(0);
        dSetMessageHandler(count_message);
        initialised = true;
    }
    World *w = new World{*c, {}};
    if (heights) {
        w->heights.resize((size_t)nrow * ncol);
        for (int r = 0; r < nrow; r++)
            for (int l = 0; l < ncol; l++) w->heights[(size_t)(nrow - 1 - r) * ncol + l] = heights[(size_t)r * ncol + l];
        w->hfield = dGeomHeightfieldDataCreate();
        dGeomHeightfieldDataBuildDouble(w->hfield, w->heights.data(), 0, (ncol - 1) * spacing, (nrow - 1) * spacing,
                                        ncol, nrow, 1.0, 0.0, kHeightfieldThickness, 0);
        w->ground_contacts = kHeightfieldContacts;
    }
    double a = c->side, s = c->slope, inv = 1.0 / std::sqrt(1.0 + s * s);
    for (int k = 0; k < copies; k++) {
        Worm m;
        m.world = dWorldCreate();
        dWorldSetGravity(m.world, 0, 0, -c->gravity);
        if (w->hfield) {
            m.ground = dCreateHeightfield(0, w->hfield, 1);
            dMatrix3 r = {1, 0, 0, 0, 0, 0, -1, 0, 0, 1, 0, 0};  // local (x, y, z) -> world (x, z, -y)
            dGeomSetRotation(m.ground, r);
            dGeomSetPosition(m.ground, cx, cy, 0);
        } else {
            m.ground = dCreatePlane(0, -s * inv, 0, inv, 0);
        }
        m.group = dJointGroupCreate(0);
        for (int i = 0; i < nb; i++) {
            dMass mass;
            dBodyID b = dBodyCreate(m.world);
            dMassSetBoxTotal(&mass, c->mass, a, a, a);
            dBodySetMass(b, &mass);
            dBodySetPosition(b, i * a, 0, 0);
            dGeomID g = dCreateBox(0, a, a, a);
            dGeomSetBody(g, b);
            m.body.push_back(b);
            m.box.push_back(g);
        }
        for (int j = 0; j < nb - 1; j++) {
            dJointID h = dJointCreateHinge(m.world, 0);
            dJointAttach(h, m.body[j], m.body[j + 1]);
            dJointSetHingeAnchor(h, (j + 0.5) * a, 0, c->hinge_height);
            dJointSetHingeAxis(h, -axes[3 * j], -axes[3 * j + 1], -axes[3 * j + 2]);
            if (c->stops != 0) {
                dJointSetHingeParam(h, dParamLoStop, -c->joint_limit);
                dJointSetHingeParam(h, dParamHiStop, c->joint_limit);
            }
            m.hinge.push_back(h);
        }
        w->worms.push_back(m);
    }
    return w;
}

void ow_destroy(void *handle) {
    World *w = static_cast<World *>(handle);
    for (Worm &m : w->worms) {
        dJointGroupDestroy(m.group);
        for (dGeomID g : m.box) dGeomDestroy(g);
        dGeomDestroy(m.ground);
        dWorldDestroy(m.world);
    }
    if (w->hfield) dGeomHeightfieldDataDestroy(w->hfield);
    delete w;
}

// Set copy k's bodies: pos (nb, 3), R (nb, 3, 3) body -> world row-major, v and w (nb, 3) world-frame
// linear and angular velocities.
void ow_set_bodies(void *handle, int k, const double *pos, const double *R, const double *v, const double *om) {
    Worm &m = static_cast<World *>(handle)->worms[k];
    for (size_t i = 0; i < m.body.size(); i++) {
        dMatrix3 r;
        for (int a = 0; a < 3; a++) {
            for (int b = 0; b < 3; b++) r[4 * a + b] = R[9 * i + 3 * a + b];
            r[4 * a + 3] = 0;
        }
        dBodySetPosition(m.body[i], pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]);
        dBodySetRotation(m.body[i], r);
        dBodySetLinearVel(m.body[i], v[3 * i], v[3 * i + 1], v[3 * i + 2]);
        dBodySetAngularVel(m.body[i], om[3 * i], om[3 * i + 1], om[3 * i + 2]);
    }
}

// Copy k's base pose and velocity and hinge state: pos (3), quat (4, w x y z), v_world (3),
// w_world (3), q (nj), qd (nj).
void ow_get(void *handle, int k, double *pos, double *quat, double *v, double *om, double *q, double *qd) {
    Worm &m = static_cast<World *>(handle)->worms[k];
    const dReal *p = dBodyGetPosition(m.body[0]), *qu = dBodyGetQuaternion(m.body[0]);
    const dReal *lv = dBodyGetLinearVel(m.body[0]), *av = dBodyGetAngularVel(m.body[0]);
    for (int a = 0; a < 3; a++) { pos[a] = p[a]; v[a] = lv[a]; om[a] = av[a]; }
    for (int a = 0; a < 4; a++) quat[a] = qu[a];
    for (size_t j = 0; j < m.hinge.size(); j++) {
        q[j] = dJointGetHingeAngle(m.hinge[j]);
        qd[j] = dJointGetHingeAngleRate(m.hinge[j]);
    }
}

// Copy k's ground height under (x, y): where a ray cast straight down from z = top, `length` long,
// meets the ground geom; NaN if it misses.
double ow_ground_ray(void *handle, int k, double x, double y, double top, double length) {
    Worm &m = static_cast<World *>(handle)->worms[k];
    dGeomID ray = dCreateRay(0, length);
    dGeomRaySet(ray, x, y, top, 0, 0, -1);
    dContactGeom hit;
    int n = dCollide(ray, m.ground, 1, &hit, sizeof(dContactGeom));
    dGeomDestroy(ray);
    return n > 0 ? (double)hit.pos[2] : NAN;
}

// One step of copy k under joint torques tau (nj) over dt.  Returns 1 if a body's velocity is
// then non-finite or past blowup_speed, else 0.
int ow_step(void *handle, int k, const double *tau, double dt) {
    World *w = static_cast<World *>(handle);
    Worm &m = w->worms[k];
    const Config &c = w->c;
    int nb = (int)m.body.size();
    for (int j = 0; j < nb - 1; j++)
        dJointAddHingeTorque(m.hinge[j], tau[j] - c.joint_damping * dJointGetHingeAngleRate(m.hinge[j]));
    for (int i = 0; i < nb; i++)
        add_contacts(w, m, m.box[i], m.ground, m.body[i], 0, w->ground_contacts, c.ground_erp, c.ground_cfm);
    if (c.self_collision != 0)
        for (int i = 0; i < nb; i++)
            for (int l = i + 2; l < nb; l++)
                add_contacts(w, m, m.box[i], m.box[l], m.body[i], m.body[l], kSelfContacts, c.self_erp, c.self_cfm);
    dWorldStep(m.world, dt);
    dJointGroupEmpty(m.group);
    for (int i = 0; i < nb; i++) {
        const dReal *v = dBodyGetLinearVel(m.body[i]), *om = dBodyGetAngularVel(m.body[i]);
        for (int a = 0; a < 3; a++)
            if (!std::isfinite(v[a]) || !std::isfinite(om[a]) || std::fabs(v[a]) >= c.blowup_speed ||
                std::fabs(om[a]) >= c.blowup_speed)
                return 1;
    }
    return 0;
}

}  // extern "C"
