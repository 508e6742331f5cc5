/* FMI 2.0 Co-Simulation FMU of model.h, through the shared ODE wrapper. */
#include "model.h"
#include "fmi2_ode.h"
