/* Sphere-capsule collider that orients the contact's first tangent along the capsule axis.

   MuJoCo's narrowphase copies each mjPreContact's tangent into mjContact.frame[3:6] and then
   completes the frame with mju_makeFrame, which keeps a tangent of squared length >= 0.25 (made
   orthogonal to the normal and normalised) and replaces a shorter one by world y (or z). The stock
   sphere-capsule collider leaves the tangent zero, so the frame follows world axes. Writing the
   capsule axis, projected onto the contact plane, into the tangent makes pair friction[0] act
   along the capsule and friction[1] across it. See ballbot_lab/balance/aniso.py for the Python
   side, which finds the address of libmujoco's mjCOLLISIONFUNC table and passes it in. */

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>

#include <mujoco/mujoco.h>

/* below this the capsule axis is the contact normal itself (the sphere touches the pole of a cap)
   and names no direction in the contact plane, so MuJoCo's default tangent stays */
#define MIN_PROJECTED_AXIS 1e-6

static mjfCollision stock_collider = NULL;

static int axis_aligned_collider(const mjModel* m, mjData* d, mjPreContact* con, int g1, int g2,
                                 mjtNum margin) {
  int ncon = stock_collider(m, d, con, g1, g2, margin);
  int capsule = m->geom_type[g2] == mjGEOM_CAPSULE ? g2 : g1;
  const mjtNum* mat = d->geom_xmat + 9 * capsule;
  mjtNum axis[3] = {mat[2], mat[5], mat[8]};

  for (int i = 0; i < ncon; i++) {
    const mjtNum* normal = con[i].normal;
    mjtNum along = axis[0] * normal[0] + axis[1] * normal[1] + axis[2] * normal[2];
    mjtNum tangent[3] = {axis[0] - along * normal[0], axis[1] - along * normal[1],
                         axis[2] - along * normal[2]};
    mjtNum norm = sqrt(tangent[0] * tangent[0] + tangent[1] * tangent[1] +
                       tangent[2] * tangent[2]);
    if (norm < MIN_PROJECTED_AXIS) {
      continue;
    }
    for (int k = 0; k < 3; k++) {
      con[i].tangent[k] = tangent[k] / norm;
    }
  }
  return ncon;
}

/* the table entry MuJoCo calls for a sphere (g1) against a capsule (g2): the driver orders each
   pair so that geom_type[g1] <= geom_type[g2] and the table's lower triangle is empty */
static mjfCollision* sphere_capsule_slot(PyObject* address) {
  void* table = PyLong_AsVoidPtr(address);
  if (table == NULL) {
    if (!PyErr_Occurred()) {
      PyErr_SetString(PyExc_ValueError, "mjCOLLISIONFUNC address is NULL");
    }
    return NULL;
  }
  return ((mjfCollision*)table) + mjGEOM_SPHERE * mjNGEOMTYPES + mjGEOM_CAPSULE;
}

static PyObject* install(PyObject* self, PyObject* address) {
  (void)self;
  mjfCollision* slot = sphere_capsule_slot(address);
  if (slot == NULL) {
    return NULL;
  }
  if (*slot == axis_aligned_collider) {
    Py_RETURN_NONE;
  }
  if (*slot == NULL) {
    PyErr_SetString(PyExc_RuntimeError, "mjCOLLISIONFUNC has no sphere-capsule collider to wrap");
    return NULL;
  }
  stock_collider = *slot;
  *slot = axis_aligned_collider;
  Py_RETURN_NONE;
}

static PyObject* uninstall(PyObject* self, PyObject* address) {
  (void)self;
  mjfCollision* slot = sphere_capsule_slot(address);
  if (slot == NULL) {
    return NULL;
  }
  if (*slot == axis_aligned_collider) {
    *slot = stock_collider;
  }
  Py_RETURN_NONE;
}

static PyObject* installed(PyObject* self, PyObject* address) {
  (void)self;
  mjfCollision* slot = sphere_capsule_slot(address);
  if (slot == NULL) {
    return NULL;
  }
  return PyBool_FromLong(*slot == axis_aligned_collider);
}

static PyMethodDef methods[] = {
    {"install", install, METH_O,
     "install(table_address): put the axis-aligned collider in the sphere-capsule slot."},
    {"uninstall", uninstall, METH_O,
     "uninstall(table_address): put the stock collider back if ours is installed."},
    {"installed", installed, METH_O,
     "installed(table_address): whether the sphere-capsule slot holds our collider."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "_aniso",
    .m_doc = "Sphere-capsule collider with the first contact tangent along the capsule axis.",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC PyInit__aniso(void) {
  PyObject* mod = PyModule_Create(&module);
  if (mod == NULL) {
    return NULL;
  }
  /* the mjModel/mjData layouts this file was compiled against; aniso.py refuses another MuJoCo */
  if (PyModule_AddIntConstant(mod, "MUJOCO_HEADER_VERSION", mjVERSION_HEADER) < 0) {
    Py_DECREF(mod);
    return NULL;
  }
  return mod;
}
