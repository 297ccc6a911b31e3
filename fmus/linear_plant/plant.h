/* Linear SISO plant  xdot = A x + b u,  y = c^T x + d u  (state dimension PLANT_NX).
 *
 * Model core shared by the FMI 2.0 and FMI 3.0 wrappers; it knows nothing about FMI.
 * The input between communication points is u(t) = u_base + du (t - t_base): du is the
 * FMI 2.0 input derivative (order 1), always 0 in FMI 3.0 and in Model Exchange.
 */
#ifndef PLANT_H
#define PLANT_H

#include <stddef.h>

#ifndef PLANT_NX
#define PLANT_NX 2
#endif
#define NX PLANT_NX
#define NAUG (NX + 2) /* augmented matrix [[A, b, 0], [0, 0, 1], [0, 0, 0]] */

/* Value references, identical in FMI 2.0 and 3.0; cosim/fmu_build.py writes the same layout
 * into modelDescription.xml. Matrix A is row-major: A[i,j] -> VR_A + (i-1)*NX + (j-1). */
#define VR_TIME 0 /* independent variable (declared in FMI 3.0 only) */
#define VR_U 1
#define VR_Y 2
#define VR_X 3
#define VR_DX (VR_X + NX)
#define VR_A (VR_DX + NX)
#define VR_B (VR_A + NX * NX)
#define VR_C (VR_B + NX)
#define VR_D (VR_C + NX)
#define VR_X0 (VR_D + 1)
#define VR_END (VR_X0 + NX)

typedef enum { KIND_UNKNOWN, KIND_TIME, KIND_INPUT, KIND_PARAMETER, KIND_CALCULATED } VarKind;

typedef struct {
    double A[NX * NX], b[NX], c[NX], d, x0[NX]; /* parameters (fixed after initialisation) */
    double x[NX];                               /* continuous state */
    double t;                                   /* model time */
    double u_base, du, t_base;                  /* u(t) = u_base + du (t - t_base) */
    /* step cache: Phi = e^{Ah}, G0 = int_0^h e^{A(h-s)} b ds, G1 = int_0^h e^{A(h-s)} b s ds */
    int cache_valid;
    double h_cached;
    double Phi[NX * NX], G0[NX], G1[NX];
} Plant;

void plant_defaults(Plant *p); /* paper plant, alpha = 5, beta = 10 */
VarKind plant_kind(unsigned vr);
void plant_var_name(unsigned vr, char *buf, size_t n);
double plant_get(const Plant *p, unsigned vr); /* vr must be known (plant_kind != KIND_UNKNOWN) */
void plant_set(Plant *p, unsigned vr, double value); /* input or parameter */
void plant_set_input_derivative(Plant *p, double du);
double plant_input(const Plant *p);
double plant_output(const Plant *p);
double plant_output_derivative(const Plant *p);
void plant_derivatives(const Plant *p, double dx[NX]);
void plant_step(Plant *p, double h);
/* Checked setter for the FMI layers: 0 on success, else -1 with the reason in err. */
int plant_try_set(Plant *p, unsigned vr, double value, int parameters_fixed, char *err, size_t n);
/* Jacobian entry d unknown / d known (knowns: x[j], u); 0 on success, -1 if not a valid pair. */
int plant_partial(const Plant *p, unsigned unknown, unsigned known, double *value);
void plant_expm(const double *M, double *E); /* E = expm(M), both NAUG x NAUG row-major */

#endif
