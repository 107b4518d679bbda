#include "x.h"
int y;
