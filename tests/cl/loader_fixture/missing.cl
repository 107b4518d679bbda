// loader fixture: an include that does not exist
#include "nowhere.h"
