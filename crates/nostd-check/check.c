/* Calls the no_std core from C: exit status 0 iff the pole length came out right. */
#include <stdio.h>
float physalpaca_nostd_check(void);
int main(void) {
    float l = physalpaca_nostd_check();
    printf("no_std core, f32: inverse-ls pole length %.4f m (truth 0.9)\n", l);
    return (l > 0.88f && l < 0.92f) ? 0 : 1;
}
