// The left half of the back wall (the gable up to the ridge), a piece of the hall's shell:
// outdoor with the other shell pieces (PRT material 6, see wall.fx), indoor alone (8); an
// outdoor-only blocker of the floor (0) and of the statue (2, 4).
/*PRT
PrtReceiver6 SHOrder(4) Rays(1024) DiffuseCoef(cPlaster)
PrtReceiver8 SHOrder(4) Rays(256) DiffuseCoef(cPlaster)
PrtBlocker0 DiffuseCoef(cPlaster)
PrtBlocker2
PrtBlocker4
*/

float3 cPlaster <string UIWidget = "Color";> = {0.75, 0.7, 0.62};

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
