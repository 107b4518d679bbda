// satbake.native.resample: (being ported from numba)
#include "common.hpp"

NB_MODULE(resample, m) {
  satbake::bind_threads(m);
}
