// satbake.native.sat_sweep: (being ported from numba)
#include "common.hpp"

NB_MODULE(sat_sweep, m) {
  satbake::bind_threads(m);
}
