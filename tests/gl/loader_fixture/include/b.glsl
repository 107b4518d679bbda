#define B 2.0
